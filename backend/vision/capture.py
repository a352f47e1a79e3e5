"""A camera that is not an MJPEG stream: RTSP, RTP described by an SDP file, or a V4L2
device, read through OpenCV's VideoCapture (its FFmpeg backend; V4L2 devices through its
V4L2 backend), decoded, and encoded to JPEG for the relay.

Two threads per camera, so that only the newest picture is ever encoded: the reader
decodes every frame as it comes (a compressed stream cannot skip frames before decoding:
each depends on the last) into a one-picture slot, and the encoder takes whatever is in
the slot when it is free; a picture replaced before it was encoded counts in
`frames_skipped`. Status, listeners and reconnection with backoff: `SourceStream`.

Capture times. FFmpeg's sources through OpenCV give no wall-clock time of capture (RTP
timestamps are relative, and OpenCV does not expose the RTCP sender reports that would
tie them to the camera's clock), so a frame is stamped when decoded (``time_source``
``"receipt"``). A V4L2 buffer carries the driver's timestamp, which most drivers take
from the monotonic clock: where it lies within the stall timeout before now it is used
(``"camera"``), else (a driver stamping with another clock) the receipt.

FFmpeg's options come from ``OPENCV_FFMPEG_CAPTURE_OPTIONS`` (``key;value|key;value``):
when the environment does not set it, `FFMPEG_CAPTURE_OPTIONS` is put there, once, before
the first source opens (RTSP over TCP, RTP and UDP allowed for SDP files, no input
buffering). The open and read timeouts are OpenCV's ``CAP_PROP_OPEN_TIMEOUT_MSEC`` and
``CAP_PROP_READ_TIMEOUT_MSEC``; a read that times out is a stall. A V4L2 read waits
``OPENCV_VIDEOIO_V4L_SELECT_TIMEOUT`` seconds, set likewise to the stall timeout.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable, Iterable
from typing import ClassVar

import cv2
import numpy as np

from protocol.camera_sources import shown_source, source_kind

from .multipart import StreamError
from .reader import Listener, SourceStream, Stalled, StreamFrame, TimeSource

FFMPEG_OPTIONS_ENV = "OPENCV_FFMPEG_CAPTURE_OPTIONS"
V4L2_TIMEOUT_ENV = "OPENCV_VIDEOIO_V4L_SELECT_TIMEOUT"  # s; OpenCV's default 10
FFMPEG_CAPTURE_OPTIONS = (
    "rtsp_transport;tcp|protocol_whitelist;file,udp,rtp,tcp,tls,crypto"
    "|fflags;nobuffer|flags;low_delay"
)
OPEN_TIMEOUT_S = 5.0  # connecting, and for RTP the first packets that show the codec
_options_lock = threading.Lock()


class CaptureError(StreamError):
    """The source could not be opened or gave an unusable picture."""


def _capture_environment(stall_timeout_s: float) -> None:
    """`FFMPEG_CAPTURE_OPTIONS`, and a V4L2 read's wait of the stall timeout (whole seconds),
    into the environment unless it sets its own (OpenCV reads both when a capture opens)."""
    with _options_lock:
        os.environ.setdefault(FFMPEG_OPTIONS_ENV, FFMPEG_CAPTURE_OPTIONS)
        os.environ.setdefault(V4L2_TIMEOUT_ENV, str(max(1, math.ceil(stall_timeout_s))))


class CaptureStream(SourceStream):
    """Reads an RTSP, SDP (RTP) or V4L2 source on two daemon threads, started at
    construction; ``jpeg_quality`` (%) for the frames relayed."""

    errors: ClassVar[tuple[type[Exception], ...]] = (OSError, StreamError, ValueError, cv2.error)

    def __init__(
        self,
        source: str,
        name: str,
        stall_timeout_s: float = 1.0,
        reconnect_s: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
        *,
        max_backoff_s: float = 5.0,
        listeners: Iterable[Listener] = (),
        jpeg_quality: int = 85,
        open_timeout_s: float = OPEN_TIMEOUT_S,
    ) -> None:
        kind = source_kind(source)
        if kind == "mjpeg":
            raise ValueError(f"camera {name}: an MJPEG stream is read by CameraStream")
        super().__init__(
            source,
            name,
            stall_timeout_s,
            reconnect_s,
            clock,
            max_backoff_s=max_backoff_s,
            listeners=listeners,
        )
        self.kind = kind
        self.jpeg_quality = jpeg_quality
        self.open_timeout_s = open_timeout_s
        self.frames_decoded = 0
        self.encode_errors = 0
        self._pending: tuple[np.ndarray, int, float, float, TimeSource] | None = None
        self._encoder = threading.Thread(target=self._encode_forever, name=f"jpeg:{name}")
        self._encoder.daemon = True
        self._encoder.start()
        self._start()

    def close(self, timeout: float = 2.0) -> None:
        """Stop both threads; the reader ends at its next frame or read timeout (the stall
        timeout) and releases the capture itself (a capture is not closed under a read)."""
        super().close(timeout)
        if self._encoder is not threading.current_thread() and self._encoder.is_alive():
            self._encoder.join(timeout)

    # the reader thread
    def _read_stream(self) -> None:
        capture = self._open()
        try:
            if not capture.isOpened():
                raise CaptureError(f"cannot open {shown_source(self.source)}")
            self._set_phase("streaming")
            last = self.clock()
            while not self._closed.is_set():
                if not capture.grab():
                    if self.clock() - last >= 0.9 * self.stall_timeout_s:
                        raise Stalled()
                    return  # the source ended the stream
                received = time.time()
                last = self.clock()
                ok, image = capture.retrieve()
                if not ok or image is None or image.size == 0:
                    continue  # a frame that does not decode; the next may
                capture_time, time_source = self._capture_time(capture, received)
                self._offer(image, received, capture_time, time_source)
        finally:
            capture.release()

    def _open(self) -> cv2.VideoCapture:
        timeouts = [
            cv2.CAP_PROP_OPEN_TIMEOUT_MSEC,
            round(self.open_timeout_s * 1000),
            cv2.CAP_PROP_READ_TIMEOUT_MSEC,
            round(self.stall_timeout_s * 1000),
        ]
        _capture_environment(self.stall_timeout_s)
        if self.kind == "v4l2":
            capture = cv2.VideoCapture(self.source, cv2.CAP_V4L2)
            capture.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # the driver's queue: one buffer
            return capture
        return cv2.VideoCapture(self.source, cv2.CAP_FFMPEG, timeouts)

    def _capture_time(self, capture: cv2.VideoCapture, received: float) -> tuple[float, TimeSource]:
        if self.kind != "v4l2":
            return received, "receipt"
        # The V4L2 backend's position is the buffer's timestamp, ms.
        age = time.monotonic() - capture.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
        if 0.0 <= age <= self.stall_timeout_s:
            return received - age, "camera"
        return received, "receipt"

    def _offer(
        self, image: np.ndarray, received: float, captured: float, time_source: TimeSource
    ) -> None:
        with self._condition:
            if self._pending is not None:
                self.frames_skipped += 1  # never encoded: a newer one came first
            self.frames_decoded += 1
            self._pending = (image, self.frames_decoded, received, captured, time_source)
            self._condition.notify_all()

    # the encoder thread
    def _encode_forever(self) -> None:
        quality = [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality]
        while True:
            with self._condition:
                self._condition.wait_for(lambda: self._closed.is_set() or self._pending is not None)
                if self._closed.is_set():
                    return
                pending, self._pending = self._pending, None
            assert pending is not None
            image, sequence, received, captured, time_source = pending
            ok, jpeg = cv2.imencode(".jpg", image, quality)
            if not ok:
                self.encode_errors += 1
                continue
            frame = StreamFrame(
                self.name, jpeg.tobytes(), sequence, captured, received, None, time_source
            )
            self._deliver(frame)
