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
of the accepted cases at 1 px, 87 % at 2 px, 83 % at 3 px; T*'s in 95 %): its cameras are
2.5 m from the work area with a 1 m baseline, the estimates are tens of degrees off, and
the Jacobian taken at the noisy taps understates the error where the noise made the
geometry look better than it is. `uw3hil study estimation --random-poses` reports it
(docs/assistance.md); it is not repeated here.

The cases are shared between the machine's cores (each case's noise is drawn from its own
seed, so the result does not depend on how they are split).
"""

import functools

import numpy as np
import pytest

from backend.vision import DegenerateTaps, EstimationConfig, Taps, checked_estimate
from backend.vision.uncertainty import CHI2_3_95

from .montecarlo import outcomes
from .scenes import Scene, axis_errors_deg

CASES = 10_000
COVERAGE, TOLERANCE = 0.95, 0.02
WIDE_DEG = 45.0
# The goal is none; the estimator's heavy tails leave a few, 2 to 7 in 10,000 here (an
# axis whose plane intersection the noise turned far off, with a margin and a bound that
# look sure). This keeps it from growing.
MAX_WIDE = 10
MIN_ACCEPTED = 500  # fewer accepted cases would prove little about the coverage


def held(estimate, scene: Scene) -> tuple:
    """Whether T*'s 95 % ellipsoid and each axis's 95 % bound hold the true error, and the
    worst axis's error (deg)."""
    u = estimate.uncertainty
    error = estimate.position - scene.origin
    angles = axis_errors_deg(estimate.rotation, scene.rotation)
    position = error @ np.linalg.solve(u.position_cov_m2, error) <= CHI2_3_95
    return (bool(position), *(angles <= np.degrees(u.axis_95_rad)).tolist(), float(angles.max()))


def judged_by(rule, scene: Scene, taps: Taps, sigma: float) -> tuple | None:
    """`held` for ``rule``'s estimate (a checked estimator), None where it refuses."""
    try:
        estimate = rule(scene.left, scene.right, taps, EstimationConfig(tap_sigma_px=sigma))
    except DegenerateTaps:
        return None
    return held(estimate, scene)


judged = functools.partial(judged_by, checked_estimate)  # the plain rule, for the workers


def summary(cases: list) -> tuple[np.ndarray, int, str]:
    """The share of accepted cases each bound held in (T*, X, Y, Z), how many were more
    than WIDE_DEG off, and a report."""
    accepted = np.array([c for c in cases if c is not None], dtype=float)
    assert len(accepted) >= MIN_ACCEPTED, f"only {len(accepted)} of {len(cases)} accepted"
    shares = accepted[:, :4].mean(axis=0)
    wide = int(np.sum(accepted[:, 4] > WIDE_DEG))
    report = (
        f"{len(accepted)} of {len(cases)} accepted; held: T* X Y Z {np.round(shares, 3)}; "
        f"{wide} more than {WIDE_DEG:g} deg off"
    )
    return shares, wide, report


@pytest.mark.slow
@pytest.mark.parametrize("sigma", [1.0, 2.0, 3.0])
def test_the_95_percent_bounds_hold_in_95_percent_of_accepted_cases(sigma):
    shares, wide, report = summary(outcomes(judged, CASES, sigma, seed=2026 + int(sigma)))
    print(f"random rigs, {sigma:g} px: {report}")
    assert np.all(np.abs(shares - COVERAGE) <= TOLERANCE), report
    assert wide <= MAX_WIDE, report
