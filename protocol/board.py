"""The calibration board both sides agree on: a ChArUco board (OpenCV's cv2.aruco).

The emulator prints it as a texture on a plane in its world; `uw3hil calibrate` detects
it in the camera streams. A real rig prints the same board (`BoardSpec.image`) and tells
the command its measured square size.

The board frame is OpenCV's: origin at the printed side's top-left corner, x along the
rows of squares (to the right on the print), y down the print, z = x x y into the board;
the printed side faces -z. Chessboard corner ``i`` lies at
``((i % (squares_x - 1) + 1) s, (i // (squares_x - 1) + 1) s, 0)`` for square size s.
"""

from __future__ import annotations

import cv2
import numpy as np
from pydantic import Field, model_validator

from .config import Section

DICTIONARIES = {
    name: getattr(cv2.aruco, name)
    for name in dir(cv2.aruco)
    if name.startswith("DICT_") and name.upper() == name
}
TEXTURE_PX_PER_SQUARE = 128


class BoardSpec(Section):
    """A ChArUco board: squares along x and y, their size and the markers' (m)."""

    squares_x: int = Field(7, ge=3, le=30, description="squares along the board's x (columns)")
    squares_y: int = Field(5, ge=3, le=30, description="squares along the board's y (rows)")
    square_m: float = Field(0.10, gt=0.0, le=1.0, description="side of a chessboard square, m")
    marker_m: float = Field(0.075, gt=0.0, le=1.0, description="side of an ArUco marker, m")
    dictionary: str = Field("DICT_4X4_50", description="the markers' cv2.aruco dictionary")

    @model_validator(mode="after")
    def _check(self) -> BoardSpec:
        if self.marker_m >= self.square_m:
            raise ValueError(
                f"marker_m ({self.marker_m}) must be smaller than square_m ({self.square_m})"
            )
        if self.dictionary not in DICTIONARIES:
            raise ValueError(
                f"unknown dictionary {self.dictionary!r}: expected one of "
                + ", ".join(sorted(DICTIONARIES))
            )
        needed = (self.squares_x * self.squares_y) // 2
        size = cv2.aruco.getPredefinedDictionary(DICTIONARIES[self.dictionary]).bytesList.shape[0]
        if needed > size:
            raise ValueError(
                f"a {self.squares_x}x{self.squares_y} board needs {needed} markers; "
                f"{self.dictionary} has {size}"
            )
        return self

    @property
    def size_m(self) -> tuple[float, float]:
        """The board's extent along x and y, m."""
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    @property
    def corner_count(self) -> int:
        """Inner chessboard corners: the points a full view gives."""
        return (self.squares_x - 1) * (self.squares_y - 1)

    def board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV board."""
        dictionary = cv2.aruco.getPredefinedDictionary(DICTIONARIES[self.dictionary])
        return cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y), self.square_m, self.marker_m, dictionary
        )

    def corners_m(self) -> np.ndarray:
        """The inner corners in the board frame, (N, 3) m, by corner id."""
        return np.asarray(self.board().getChessboardCorners(), dtype=float).reshape(-1, 3)

    def image(self, px_per_square: int = TEXTURE_PX_PER_SQUARE) -> np.ndarray:
        """The printed board, (H, W) uint8 grey, no margin: row 0 is the board's y = 0."""
        width, height = self.squares_x * px_per_square, self.squares_y * px_per_square
        return self.board().generateImage((width, height), marginSize=0, borderBits=1)


DEFAULT_BOARD = BoardSpec()
