"""Marine snow: small bright particles drifting slowly in the water in front of the camera.

The particles live in a box in the camera frame (they travel with the ROV) and their
positions are a pure function of (seed, time): a steady drift (sinking, plus a sideways
current) with a per-particle velocity and a slow wobble, wrapped around the box so the
count in the box stays constant (about 40 % are in view at once). They are drawn with the
true lens as soft dots (a faint halo and a brighter core, antialiased) over the scene.
The NumPy renderer has no depth test (the box ends nearer than the arm's work area);
the GL renderer hides a particle whose centre lies behind the scene (`unhidden`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import cv2
import numpy as np

from .projection import Lens
from .underwater import UnderwaterLook, lamp_factor

SNOW_NEAR_M = 0.2
SNOW_FAR_M = 1.2  # the work area of the default cameras is ~1.7 m away
SNOW_SIZE_M = (1.0e-3, 4.0e-3)  # particle diameters
SNOW_DRIFT_BASE = np.array([0.3, 0.5, -1.0]) / math.sqrt(1.34)  # sinking, some current
WOBBLE_M = 0.01
WOBBLE_HZ = (0.05, 0.3)
MIN_RADIUS_PX = 0.6
MAX_RADIUS_PX = 5.0
HALO = 0.35  # halo brightness relative to the core
SNOW_RGB = (0.85, 0.95, 1.0)
SNOW_STREAM = 0x534E  # separates the snow's random stream from the noise's
SHIFT = 4  # fixed-point bits of cv2 drawing coordinates


class MarineSnow:
    """``count`` particles for one camera; ``draw`` paints those in view at ``time_s``."""

    def __init__(
        self, look: UnderwaterLook, lens: Lens, R_base_camera: np.ndarray, seed: int
    ) -> None:
        self.look, self.lens = look, lens
        count = look.marine_snow
        rng = np.random.default_rng([seed, SNOW_STREAM])
        xmin, xmax, ymin, ymax = lens.visible
        self.lo = np.array([xmin * SNOW_FAR_M, ymin * SNOW_FAR_M, SNOW_NEAR_M])
        self.span = np.array([xmax * SNOW_FAR_M, ymax * SNOW_FAR_M, SNOW_FAR_M]) - self.lo
        self.start = self.lo + rng.random((count, 3)) * self.span
        drift = look.snow_drift_m_s
        mean = drift * (R_base_camera.T @ SNOW_DRIFT_BASE)  # base-frame drift, camera axes
        self.velocity = mean + rng.normal(0.0, 0.5 * drift, (count, 3))
        self.omega = 2.0 * math.pi * rng.uniform(*WOBBLE_HZ, (count, 3))
        self.phase = rng.uniform(0.0, 2.0 * math.pi, (count, 3))
        self.size = rng.uniform(*SNOW_SIZE_M, count)
        self.brightness = rng.uniform(0.4, 1.0, count)

    def positions(self, time_s: float) -> np.ndarray:
        """Particle positions (N, 3) in the camera frame at ``time_s``, m."""
        moved = self.start + self.velocity * time_s
        moved += WOBBLE_M * np.sin(self.omega * time_s + self.phase)
        return self.lo + np.mod(moved - self.lo, self.span)

    def draw(
        self,
        image: np.ndarray,
        time_s: float,
        antialias: bool = True,
        unhidden: Callable[[np.ndarray], np.ndarray] | None = None,
        colour: np.ndarray | None = None,
    ) -> None:
        """Paint the particles in view onto ``image`` (H, W, 3) uint8 BGR, in place.

        ``unhidden``: given the particles in view (M, 3), camera frame, m, the (M,) bool
        mask of those that nothing nearer hides (default: all). ``colour``: the dots'
        colour at each pixel (H * W, 3) float BGR, 8-bit units (default: `SNOW_RGB`); an
        image already veiled takes the veiled snow colour, so the dots look veiled too.
        """
        p = self.positions(time_s)
        xmin, xmax, ymin, ymax = self.lens.visible
        x, y = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
        seen = (x > xmin) & (x < xmax) & (y > ymin) & (y < ymax)
        if unhidden is not None and seen.any():
            seen[seen] = unhidden(p[seen])
        p = p[seen]
        if len(p) == 0:
            return
        uv = self.lens.project(p)
        distance = np.linalg.norm(p, axis=1)
        look = self.look
        strength = self.brightness[seen] * np.exp(-look.attenuation_per_m[1] * distance)
        strength *= lamp_factor(look, p / distance[:, None])
        h, w = image.shape[:2]
        col = np.clip(np.round(uv[:, 0]).astype(int), 0, w - 1)
        row = np.clip(np.round(uv[:, 1]).astype(int), 0, h - 1)
        under = image[row, col].astype(float)  # blend with what is there: translucent dots
        snow = snow_bgr() if colour is None else colour[row * w + col]
        towards = snow - under
        core = (under + strength[:, None] * towards).tolist()
        halo = (under + HALO * strength[:, None] * towards).tolist()
        radius = np.clip(self.lens.K[0, 0] * self.size[seen] / (2.0 * p[:, 2]), MIN_RADIUS_PX, None)
        radius = np.minimum(radius, MAX_RADIUS_PX)
        scale = 1 << SHIFT
        centres = np.round(uv * scale).astype(int).tolist()
        r_core = np.round(radius * scale).astype(int).tolist()
        r_halo = np.round(2.0 * radius * scale).astype(int).tolist()
        line = cv2.LINE_AA if antialias else cv2.LINE_8
        for i, centre in enumerate(centres):
            cv2.circle(image, centre, r_halo[i], halo[i], -1, line, SHIFT)
            cv2.circle(image, centre, r_core[i], core[i], -1, line, SHIFT)


def snow_bgr() -> np.ndarray:
    """The dots' own colour (3,) BGR, 8-bit units."""
    return 255.0 * np.array(SNOW_RGB[::-1])
