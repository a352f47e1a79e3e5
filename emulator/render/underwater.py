"""The underwater look: water colour and attenuation, lamps, backscatter, vignetting, noise.

Per polygon (NumPy renderer) or per pixel (GL renderer): Lambert with the light at the
camera (the ROV's lamps sit beside it), optionally limited to the lamps' cone and falling
off with distance, then the water between the surface and the camera over its distance
d (m), per channel::

    c' = c exp(-beta d) + water (1 - exp(-beta d))

Per image (precomputed once per camera, applied as one gain and one offset map): a
background of water colour, brighter toward the surface; a backscatter veil, brighter
toward the lamps' direction; radial vignetting. Then seeded Gaussian sensor noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated

import cv2
import numpy as np
from pydantic import Field

from protocol.config import Section

from .projection import Lens

Unit = Annotated[float, Field(ge=0.0, le=1.0)]
PerMetre = Annotated[float, Field(ge=0.0, le=5.0)]

LAMP_FALLOFF_DEG = 12.0  # soft edge of the lamps' cone
LAMP_OUTSIDE = 0.25  # lamp light left outside the cone (spill), fraction
NOISE_PAD_PX = 64  # the noise bank is larger than the image; each frame takes a window
NOISE_STREAM = 0x4E4F  # separates the noise's random stream from the marine snow's


class UnderwaterLook(Section):
    """How the water changes the picture (``UnderwaterLook.plain()``: all effects off)."""

    water_rgb: tuple[Unit, Unit, Unit] = Field(
        default=(0.05, 0.30, 0.35), description="colour of the water (background, far haze), rgb"
    )
    attenuation_per_m: tuple[PerMetre, PerMetre, PerMetre] = Field(
        default=(0.45, 0.12, 0.10),
        description="beta per channel r, g, b, 1/m: c' = c e^(-beta d) + water (1 - e^(-beta d))",
    )
    backscatter: float = Field(
        default=0.25, ge=0.0, le=1.0, description="strength of the lamp-lit veil, 0..1"
    )
    vignetting: float = Field(
        default=0.45, ge=0.0, le=1.0, description="darkening of the image corners, fraction"
    )
    noise_sigma: float = Field(
        default=2.5, ge=0.0, le=20.0, description="sensor noise, standard deviation, 8-bit units"
    )
    marine_snow: int = Field(
        default=400, ge=0, le=2000, description="particles in the volume in front of the camera"
    )
    snow_drift_m_s: float = Field(
        default=0.03, ge=0.0, le=0.5, description="typical drift speed of marine snow, m/s"
    )
    light_cone: bool = Field(default=True, description="light only within the lamps' cone")
    light_cone_deg: float = Field(
        default=35.0, ge=5.0, le=85.0, description="half angle of the lamps' cone, deg"
    )
    light_tilt_deg: float = Field(
        default=10.0, ge=-45.0, le=45.0, description="lamps' axis below the optical axis, deg"
    )
    ambient: float = Field(
        default=0.3, ge=0.0, le=1.0, description="light not from the lamps (1: flat colour)"
    )
    background_gradient: float = Field(
        default=0.5, ge=0.0, le=1.0, description="background brighter looking up, fraction"
    )
    lamp_range_m: float = Field(
        default=3.0,
        ge=0.0,
        le=100.0,
        description="the lamps' light halves at this distance (1 / (1 + (d / range)^2)), m; "
        "0: no falloff",
    )
    sediment: float = Field(
        default=0.35,
        ge=0.0,
        le=1.0,
        description="grain of the seabed (sand patches, ripples; GL renderer only), 0..1",
    )

    @classmethod
    def plain(cls) -> UnderwaterLook:
        """Every effect off: exact flat colours on a uniform water background (for tests)."""
        return cls(
            attenuation_per_m=(0.0, 0.0, 0.0),
            backscatter=0.0,
            vignetting=0.0,
            noise_sigma=0.0,
            marine_snow=0,
            light_cone=False,
            ambient=1.0,
            background_gradient=0.0,
            lamp_range_m=0.0,
            sediment=0.0,
        )


def lamp_axis(look: UnderwaterLook) -> np.ndarray:
    """The lamps' axis in the camera frame (unit): the optical axis tilted toward image down."""
    tilt = math.radians(look.light_tilt_deg)
    return np.array([0.0, math.sin(tilt), math.cos(tilt)])


def lamp_factor(look: UnderwaterLook, directions: np.ndarray) -> np.ndarray:
    """Lamp light reaching unit directions (..., 3), camera frame: 1 in the cone, spill out."""
    if not look.light_cone:
        return np.ones(directions.shape[:-1], dtype=directions.dtype)
    cos_angle = directions @ lamp_axis(look).astype(directions.dtype)
    inner = math.cos(math.radians(look.light_cone_deg))
    outer = math.cos(math.radians(min(89.0, look.light_cone_deg + LAMP_FALLOFF_DEG)))
    t = np.clip((cos_angle - outer) / (inner - outer), 0.0, 1.0)
    return LAMP_OUTSIDE + (1.0 - LAMP_OUTSIDE) * t * t * (3.0 - 2.0 * t)  # smoothstep


def lamp_range_factor(look: UnderwaterLook, distance_m: np.ndarray) -> np.ndarray:
    """The lamps' light at ``distance_m`` (m) relative to close by: 1 / (1 + (d / range)^2)."""
    if look.lamp_range_m <= 0.0:
        return np.ones_like(distance_m)
    return 1.0 / (1.0 + (distance_m / look.lamp_range_m) ** 2)


def shade(
    look: UnderwaterLook, rgb: np.ndarray, normals: np.ndarray, points: np.ndarray
) -> np.ndarray:
    """Polygon colours (P, 3) BGR in 8-bit units from rgb (P, 3) 0..1, lit at ``points``.

    ``normals`` and ``points`` (P, 3) in the camera frame, m. Lambert with the light at the
    camera, so cos = |n . view| (two-sided: planes have no back), then the water over the
    distance from the camera to the point.
    """
    distance = np.linalg.norm(points, axis=1)
    view = points / np.maximum(distance, 1e-9)[:, None]
    lambert = np.abs(np.einsum("ij,ij->i", normals, view))
    lamp = lamp_factor(look, view) * lamp_range_factor(look, distance)
    light = look.ambient + (1.0 - look.ambient) * lambert * lamp
    transmit = np.exp(-np.outer(distance, look.attenuation_per_m))
    colour = rgb * light[:, None] * transmit + np.asarray(look.water_rgb) * (1.0 - transmit)
    return 255.0 * colour[:, ::-1]


@dataclass(frozen=True)
class Backdrop:
    """What does not depend on the scene, per camera.

    background (H, W, 3) uint8 BGR; gain (H, W, 3) float32 = vignetting x (1 - veil) and
    offset (H, W, 3) float32, 8-bit units = vignetting x veil x veil colour, both None when
    the look has neither vignetting nor backscatter (output = background + polygons).
    """

    background: np.ndarray
    gain: np.ndarray | None
    offset: np.ndarray | None
    gain_u8: np.ndarray | None = field(init=False, repr=False)
    offset_u8: np.ndarray | None = field(init=False, repr=False)

    def __post_init__(self) -> None:
        # 8-bit copies for `finish` (gain in 1/255): integer arithmetic is the fast path.
        fixed = self.gain is not None and self.offset is not None
        gain8 = np.round(255.0 * self.gain).astype(np.uint8) if fixed else None
        offset8 = np.round(self.offset).astype(np.uint8) if fixed else None
        object.__setattr__(self, "gain_u8", gain8)
        object.__setattr__(self, "offset_u8", offset8)


def backdrop(look: UnderwaterLook, lens: Lens, R_base_camera: np.ndarray) -> Backdrop:
    """The background, veil and vignetting of one camera."""
    water = np.asarray(look.water_rgb, dtype=np.float32)
    h, w = lens.height, lens.width
    need_rays = look.background_gradient > 0.0 or look.backscatter > 0.0
    rays = lens.rays() if need_rays else None
    if look.background_gradient > 0.0:
        up = (R_base_camera.T @ np.array([0.0, 0.0, 1.0])).astype(np.float32)  # base +z
        brightness = 1.0 + look.background_gradient * (rays @ up)
        rgb = np.clip(water * brightness[..., None], 0.0, 1.0)
    else:
        rgb = np.broadcast_to(water, (h, w, 3))
    background = np.ascontiguousarray(np.round(255.0 * rgb[..., ::-1]).astype(np.uint8))
    if look.vignetting == 0.0 and look.backscatter == 0.0:
        return Backdrop(background, None, None)
    veil = np.zeros((h, w), np.float32)
    if look.backscatter > 0.0:
        toward = 0.5 + 0.5 * (rays @ lamp_axis(look).astype(np.float32))
        veil = look.backscatter * toward**2 * lamp_factor(look, rays)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    cx, cy = lens.K[0, 2], lens.K[1, 2]
    r2 = ((xs - cx) ** 2 + (ys - cy) ** 2) / ((w / 2.0) ** 2 + (h / 2.0) ** 2)
    vignette = np.clip(1.0 - look.vignetting * r2, 0.0, 1.0)
    veil_bgr = 255.0 * np.sqrt(water[::-1])  # the water's hue, lit: brighter than the water
    gain = (vignette * (1.0 - veil))[..., None] * np.ones(3, np.float32)
    offset = (vignette * veil)[..., None] * veil_bgr
    return Backdrop(background, gain.astype(np.float32), offset.astype(np.float32))


def time_key(time_s: float) -> int:
    """A non-negative integer naming an instant (to the microsecond), for seeding."""
    return round(time_s * 1e6) % (1 << 63)


class SensorNoise:
    """Gaussian noise, 8-bit units: a window of a seeded bank, placed by (seed, time)."""

    def __init__(self, height: int, width: int, sigma: float, seed: int) -> None:
        self.height, self.width, self.seed = height, width, seed
        rng = np.random.default_rng([seed, NOISE_STREAM])
        shape = (height + NOISE_PAD_PX, width + NOISE_PAD_PX, 3)
        self.bank = rng.standard_normal(shape, dtype=np.float32) * np.float32(sigma)
        self.bank_i16 = np.round(self.bank).astype(np.int16)  # whole 8-bit units, for `finish`
        # Its positive and negative parts as uint8: two saturating uint8 operations give
        # exactly the saturated int16 sum (only one part is non-zero per element), ~8x faster.
        self.bank_up = np.clip(self.bank_i16, 0, 255).astype(np.uint8)
        self.bank_down = np.clip(-self.bank_i16, 0, 255).astype(np.uint8)

    def window(self, time_s: float) -> np.ndarray:
        """The noise of the frame at ``time_s`` (H, W, 3) float32 (a view of the bank)."""
        dy, dx = self.offset(time_s)
        return self.bank[dy : dy + self.height, dx : dx + self.width]

    def window_i16(self, time_s: float) -> np.ndarray:
        """`window` rounded to whole 8-bit units, (H, W, 3) int16 (a view of the bank)."""
        dy, dx = self.offset(time_s)
        return self.bank_i16[dy : dy + self.height, dx : dx + self.width]

    def windows_u8(self, time_s: float) -> tuple[np.ndarray, np.ndarray]:
        """`window_i16`'s positive and negative parts, (H, W, 3) uint8 each (views)."""
        dy, dx = self.offset(time_s)
        rows, cols = slice(dy, dy + self.height), slice(dx, dx + self.width)
        return self.bank_up[rows, cols], self.bank_down[rows, cols]

    def offset(self, time_s: float) -> tuple[int, int]:
        """Where the frame at ``time_s`` takes its window of the bank: (rows, columns)."""
        rng = np.random.default_rng([self.seed, NOISE_STREAM, time_key(time_s)])
        dy, dx = rng.integers(0, NOISE_PAD_PX + 1, size=2)
        return int(dy), int(dx)


def finish(
    image: np.ndarray, backdrop: Backdrop, noise: SensorNoise | None, time_s: float
) -> np.ndarray:
    """Veil and vignetting (one gain and offset map), then noise, in 8-bit arithmetic
    (each step rounds and saturates); ``image`` (H, W, 3) uint8 BGR is not changed."""
    out = veil(image, backdrop)
    if noise is None:
        return out
    return add_noise(image.copy() if out is image else out, noise, time_s)


def veil(
    image: np.ndarray, backdrop: Backdrop, rows: slice = slice(None), cols: slice = slice(None)
) -> np.ndarray:
    """Veil and vignetting of ``image``, the region ``rows``, ``cols`` of the camera's
    (default: all of it), as a new array; ``image`` itself when the look has neither."""
    if backdrop.gain_u8 is None:
        return image
    out = cv2.multiply(image, backdrop.gain_u8[rows, cols], scale=1.0 / 255.0)
    return cv2.add(out, backdrop.offset_u8[rows, cols], dst=out)


def add_noise(image: np.ndarray, noise: SensorNoise, time_s: float) -> np.ndarray:
    """``image`` (H, W, 3) uint8 with the frame's sensor noise added, in place."""
    up, down = noise.windows_u8(time_s)
    cv2.add(image, up, dst=image)  # = saturate(image + window_i16), exactly
    return cv2.subtract(image, down, dst=image)
