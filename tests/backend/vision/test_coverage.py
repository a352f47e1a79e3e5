"""The 95 % bounds hold 95 % of the time: over 10,000 random cases per noise level, the
true error of every estimate `checked_estimate` accepts lies within its predicted bounds
in 95 +- 2 % of them (T*: the Mahalanobis distance against the chi-square with 3 degrees
of freedom; each axis: its angle to the true one against its bound), and hardly any (at
most 10 in 10,000 cases; the goal is none) is more than 45 deg off.

The cases: random object poses seen by the rig's cameras, and random stereo rigs
(scenes.random_scene); the truth and the taps come from the scenes (OpenCV's projection),
never from the estimator. Each test takes some 10 s (10,000 estimates with their
uncertainty, about 13 estimates each; 20-45 s on this project's two-core machine), hence
the mark: they run with the suite, and ``-m "not slow"`` leaves them out while working on
something else.

On the rig's own cameras the first order falls short (the axes' bounds hold in about 93 %
of the accepted cases at 1 px, 87 % at 2 px, 83 % at 3 px; T*'s in 95 %; see
docs/assistance.md): its cameras are 2.5 m from the work area with a 1 m baseline, the
estimates are tens of degrees off, and the Jacobian taken at the noisy taps understates the
error where the noise made the geometry look better than it is. Those three cases are
expected to fail (strictly: a fix must show here).
"""

import numpy as np
import pytest

from backend.vision import DegenerateTaps, EstimationConfig, ImageTaps, Taps, checked_estimate
from backend.vision.uncertainty import CHI2_3_95

from .scenes import axis_errors_deg, in_both_images, random_rig_scene, random_scene

CASES = 10_000
COVERAGE, TOLERANCE = 0.95, 0.02
WIDE_DEG = 45.0
# The goal is none; the estimator's heavy tails leave a few, 2 to 7 in 10,000 here (an
# axis whose plane intersection the noise turned far off, with a margin and a bound that
# look sure). This keeps it from growing.
MAX_WIDE = 10
MIN_ACCEPTED = 500  # fewer accepted cases would prove little about the coverage
SHORT_ON_THE_RIG = pytest.mark.xfail(
    strict=True, reason="first order at the noisy taps: the rig's bounds fall short (93-82 %)"
)


def scenes(kind: str, rng: np.random.Generator, left, right):
    for _ in range(CASES):
        if kind == "rig":
            yield random_rig_scene(rng, left, right)
            continue
        while not in_both_images(scene := random_scene(rng)):
            pass
        yield scene


@pytest.mark.slow
@pytest.mark.parametrize(
    ("kind", "sigma"),
    [
        pytest.param("rig", 1.0, marks=SHORT_ON_THE_RIG),
        pytest.param("rig", 2.0, marks=SHORT_ON_THE_RIG),
        pytest.param("rig", 3.0, marks=SHORT_ON_THE_RIG),
        ("random rigs", 1.0),
        ("random rigs", 2.0),
        ("random rigs", 3.0),
    ],
)
def test_the_95_percent_bounds_hold_in_95_percent_of_accepted_cases(left, right, kind, sigma):
    rng = np.random.default_rng([2026, int(sigma), len(kind)])
    config = EstimationConfig(tap_sigma_px=sigma)
    position, axes, worst = [], [], []
    for scene in scenes(kind, rng, left, right):
        exact = scene.taps()
        noisy = np.array([exact.left, exact.right]) + rng.normal(0.0, sigma, (2, 3, 2))
        taps = Taps(*(ImageTaps(*(tuple(p) for p in image.tolist())) for image in noisy))
        try:
            estimate = checked_estimate(scene.left, scene.right, taps, config)
        except DegenerateTaps:
            continue
        u = estimate.uncertainty
        error = estimate.position - scene.origin
        position.append(error @ np.linalg.solve(u.position_cov_m2, error) <= CHI2_3_95)
        angles = axis_errors_deg(estimate.rotation, scene.rotation)
        axes.append(angles <= np.degrees(u.axis_95_rad))
        worst.append(angles.max())
    assert len(position) >= MIN_ACCEPTED, f"only {len(position)} of {CASES} accepted"
    held = [np.mean(position), *np.mean(axes, axis=0)]
    report = f"{len(position)} accepted; held: T* {held[0]:.3f}, X Y Z " + " ".join(
        f"{h:.3f}" for h in held[1:]
    )
    wide = int(np.sum(np.array(worst) > WIDE_DEG))
    print(f"{kind}, {sigma:g} px: {report}; {wide} more than {WIDE_DEG:g} deg off")
    assert all(abs(h - COVERAGE) <= TOLERANCE for h in held), report
    assert wide <= MAX_WIDE, f"{wide} accepted estimates more than {WIDE_DEG:g} deg off; {report}"
