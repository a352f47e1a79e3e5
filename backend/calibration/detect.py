"""The board in one image: its ChArUco corners, sub-pixel, with their ids."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from protocol.board import BoardSpec

MIN_CORNERS = 6  # fewer do not fix a view's pose (and OpenCV's own checks need 4+)
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)


@dataclass(frozen=True)
class Detection:
    """The board's corners seen in one image: ``ids`` (N,) int, ``pixels`` (N, 2) px,
    ``points_m`` (N, 3) the same corners in the board frame; ``full``: all of them."""

    ids: np.ndarray
    pixels: np.ndarray
    points_m: np.ndarray
    full: bool

    @property
    def count(self) -> int:
        return len(self.ids)

    def usable(self) -> bool:
        """Enough corners, not all on one line, to take part in a calibration."""
        if self.count < MIN_CORNERS:
            return False
        centred = self.points_m[:, :2] - self.points_m[:, :2].mean(axis=0)
        return bool(np.linalg.svd(centred, compute_uv=False)[-1] > 1e-6)


class BoardDetector:
    """Finds one board in grey or BGR images (`cv2.aruco.CharucoDetector`)."""

    def __init__(self, spec: BoardSpec) -> None:
        self.spec = spec
        self.board = spec.board()
        parameters = cv2.aruco.DetectorParameters()
        parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        charuco = cv2.aruco.CharucoParameters()
        charuco.minMarkers = 1
        self._detector = cv2.aruco.CharucoDetector(self.board, charuco, parameters)
        self._corners = spec.corners_m()

    def detect(self, image: np.ndarray) -> Detection | None:
        """The board's corners in ``image``, None where fewer than `MIN_CORNERS` show."""
        grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        corners, ids, _, _ = self._detector.detectBoard(grey)
        if ids is None or len(ids) < MIN_CORNERS:
            return None
        ids = ids.ravel().astype(int)
        order = np.argsort(ids)
        pixels = corners.reshape(-1, 2)[order].astype(np.float64)
        ids = ids[order]
        full = len(ids) == self.spec.corner_count
        return Detection(ids, pixels, self._corners[ids], full)
