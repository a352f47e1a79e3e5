"""The underwater look: attenuation, vignetting, backscatter, lamps, noise, marine snow."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from emulator.render.snow import MarineSnow
from emulator.render.underwater import UnderwaterLook

from .conftest import Part, facing, opencv_project, point_at_pixel

NOISE_SIGMA = 6.0
NOISE_SIGMA_TOLERANCE = 0.05  # relative; ~10^6 samples estimate sigma to ~0.1 %
NOISE_MEAN_TOLERANCE = 0.1  # 8-bit units
PATCH_PX = 3  # half size of the patch whose mean colour is compared


# A dot blended over the veiled image rounds in other 8-bit steps than the veil over it.
SNOW_VEIL_MAX_DIFF = 4
SNOW_VEIL_MEAN_DIFF = 1.5  # over the pixels the dots change


def look(**changes) -> UnderwaterLook:
    """The plain look with some effects switched on (validated)."""
    return UnderwaterLook.model_validate({**UnderwaterLook.plain().model_dump(), **changes})


def patch_mean(image: np.ndarray, uv) -> np.ndarray:
    """Mean BGR of the (2 PATCH_PX + 1)^2 patch around ``uv``."""
    u, v = np.round(uv).astype(int)
    return image[v - PATCH_PX : v + PATCH_PX + 1, u - PATCH_PX : u + PATCH_PX + 1].mean(axis=(0, 1))


def test_plain_is_everything_off():
    plain = UnderwaterLook.plain()
    assert plain.attenuation_per_m == (0.0, 0.0, 0.0)
    assert plain.backscatter == plain.vignetting == plain.noise_sigma == 0.0
    assert plain.marine_snow == 0 and not plain.light_cone and plain.ambient == 1.0


@pytest.mark.parametrize(
    "bad",
    [
        {"noise_sigma": 25.0},
        {"marine_snow": 5000},
        {"water_rgb": (0.1, 1.2, 0.3)},
        {"attenuation_per_m": (-0.1, 0.1, 0.1)},
        {"vignetting": 1.5},
        {"fog": 1.0},
    ],
)
def test_out_of_bounds_settings_are_refused(bad):
    with pytest.raises(ValidationError):
        UnderwaterLook.model_validate(bad)


def test_far_white_is_darker_and_bluer_green_than_near_white(renderer_cls, rig_cameras):
    calibration = rig_cameras.left
    renderer = renderer_cls(calibration, look(attenuation_per_m=(0.45, 0.12, 0.10)))
    means = []
    for depth in (0.8, 3.0):
        centre = point_at_pixel(calibration, (320, 240), depth)
        box = Part("plane", (0.5, 0.5), facing(calibration, centre), (1.0, 1.0, 1.0))
        image = renderer.render([box])
        means.append(patch_mean(image, opencv_project(calibration, [centre])[0]))
    (b_near, g_near, r_near), (b_far, g_far, r_far) = means
    assert b_far < b_near and g_far < g_near and r_far < r_near
    assert r_far / r_near < g_far / g_near and r_far / r_near < b_far / b_near  # red goes first
    assert r_far < g_far and r_far < b_far  # far white has turned blue-green


def test_vignetting_darkens_the_corners_of_a_uniform_scene(renderer_cls, rig_cameras):
    calibration = rig_cameras.left
    flat = renderer_cls(calibration, UnderwaterLook.plain()).render([])
    assert (flat[0, 0] == flat[240, 320]).all()  # the plain background is uniform
    image = renderer_cls(calibration, look(vignetting=0.5)).render([])
    centre = patch_mean(image, (320, 240)).sum()
    for corner in [(PATCH_PX, PATCH_PX), (636, PATCH_PX), (PATCH_PX, 476), (636, 476)]:
        assert patch_mean(image, corner).sum() < 0.7 * centre


def test_backscatter_veil_is_brightest_toward_the_lamps(renderer_cls, rig_cameras):
    calibration = rig_cameras.left
    image = renderer_cls(calibration, look(backscatter=0.5, light_tilt_deg=20.0)).render([])
    # the lamps point 20 deg below the optical axis: toward the image's lower middle
    lamp_row = calibration.cy + calibration.fy * np.tan(np.radians(20.0))
    toward, away = patch_mean(image, (320, lamp_row)), patch_mean(image, (320, 5))
    assert toward.sum() > away.sum() > renderer_cls(calibration, look()).render([])[5, 320].sum()


def test_light_cone_lights_the_middle_of_a_wall(renderer_cls, rig_cameras):
    calibration = rig_cameras.left
    renderer = renderer_cls(
        calibration, look(light_cone=True, light_cone_deg=10.0, light_tilt_deg=0.0, ambient=0.2)
    )
    t, axis = calibration.t_base_camera(), calibration.R_base_camera()[:, 2]
    wall = Part("plane", (6.0, 6.0), facing(calibration, t + 1.5 * axis), (1.0, 1.0, 1.0))
    image = renderer.render([wall])
    assert patch_mean(image, (320, 240)).sum() > 2.0 * patch_mean(image, (600, 440)).sum()


def test_noise_is_reproducible_for_a_seed_and_differs_between_seeds(renderer_cls, rig_cameras):
    calibration = rig_cameras.left
    clean = renderer_cls(calibration, UnderwaterLook.plain()).render([]).astype(float)
    noisy = look(noise_sigma=NOISE_SIGMA)
    a = renderer_cls(calibration, noisy, seed=1).render([], 1.0)
    again = renderer_cls(calibration, noisy, seed=1).render([], 1.0)
    other = renderer_cls(calibration, noisy, seed=2).render([], 1.0)
    later = renderer_cls(calibration, noisy, seed=1).render([], 1.05)
    np.testing.assert_array_equal(a, again)
    assert (a != other).mean() > 0.5 and (a != later).mean() > 0.5
    residual = a.astype(float) - clean  # the background is far from 0 and 255: no clipping
    assert residual.std() == pytest.approx(NOISE_SIGMA, rel=NOISE_SIGMA_TOLERANCE)
    assert abs(residual.mean()) < NOISE_MEAN_TOLERANCE


def test_marine_snow_drifts_slowly_and_deterministically(renderer_cls, rig_cameras):
    calibration = rig_cameras.left
    snowy = look(marine_snow=300, light_cone=True)
    renderer = renderer_cls(calibration, snowy, seed=3)
    empty = renderer_cls(calibration, UnderwaterLook.plain()).render([])
    first = renderer.render([], 0.0)
    assert (first != empty).any(axis=2).sum() > 100  # particles are drawn
    np.testing.assert_array_equal(first, renderer_cls(calibration, snowy, seed=3).render([], 0.0))
    assert (renderer.render([], 5.0) != first).any()
    # in 0.1 s particles move a little (m/s drift), not jump: except those wrapping round
    snow = MarineSnow(snowy, renderer.lens, calibration.R_base_camera(), seed=3)
    step = np.linalg.norm(snow.positions(0.1) - snow.positions(0.0), axis=1)
    assert np.median(step) < 0.02 and np.median(step) > 0.0
    p = snow.positions(123.4)
    assert ((p >= snow.lo) & (p <= snow.lo + snow.span)).all()


def test_snow_drawn_in_the_veiled_colour_over_the_veiled_image_is_the_snow_veiled(rig_cameras):
    """The GL renderer veils an image before its snow is drawn; the oracle: the snow drawn
    first and the whole veiled after, as `finish` does."""
    from emulator.render.projection import Lens
    from emulator.render.snow import snow_bgr
    from emulator.render.underwater import backdrop, veil

    calibration = rig_cameras.left
    lens, R = Lens(calibration), calibration.R_base_camera()
    snowy = look(marine_snow=600, light_cone=True, backscatter=0.25, vignetting=0.45)
    drop = backdrop(snowy, lens, R)
    snowed = drop.background.copy()
    MarineSnow(snowy, lens, R, seed=2).draw(snowed, 0.3)
    expected = veil(snowed, drop)
    veiled = veil(drop.background, drop)
    colour = (snow_bgr() * drop.gain + drop.offset).reshape(-1, 3)
    MarineSnow(snowy, lens, R, seed=2).draw(veiled, 0.3, colour=colour)
    dots = (snowed != drop.background).any(axis=2)
    assert dots.sum() > 100  # there is snow to compare
    diff = np.abs(veiled.astype(int) - expected)
    assert diff.max() <= SNOW_VEIL_MAX_DIFF and diff[dots].mean() < SNOW_VEIL_MEAN_DIFF
