"""Still images of a rendered frame: JPEG bytes for snapshots and the MJPEG streams."""

from __future__ import annotations

import cv2
import numpy as np


def encode_jpeg(image: np.ndarray, quality: int = 80) -> bytes:
    """JPEG bytes of an (H, W, 3) uint8 BGR image (or (H, W) grey), ``quality`` 1..100."""
    if not 1 <= quality <= 100:
        raise ValueError(f"JPEG quality must be 1..100, got {quality}")
    grey_or_bgr = image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)
    if image.dtype != np.uint8 or not grey_or_bgr:
        raise ValueError(
            f"expected an (H, W, 3) or (H, W) uint8 image, got {image.shape} {image.dtype}"
        )
    ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"OpenCV could not encode the {image.shape} image as JPEG")
    return encoded.tobytes()
