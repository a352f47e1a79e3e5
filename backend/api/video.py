"""Camera frames to one WebSocket client: the binary message (docs/api.md, "Camera
frames"), a one-frame slot per camera, and, for a client that acknowledges frames, at
most one frame per camera in flight.

A frame older than the age limit when its turn comes is dropped, not sent. A client that
acknowledges frames gets the next one, the newest there is then, once the last is
acknowledged, so no buffer between here and its screen can fill with old frames; others
get each frame once the previous send has been taken by the transport.
"""

from __future__ import annotations

import contextlib
import json
import math
import struct
import time
from collections.abc import Awaitable, Callable

from ..vision.stream import StreamFrame

FRAME_HEADER = struct.Struct(">4sBBHIdd")  # docs/api.md: magic, version, camera, seq, times
FRAME_TIMES = struct.Struct(">dd")  # version 2 adds: served by the camera, received here
FRAME_MAGIC, FRAME_VERSION, FRAME_VERSION_TIMED = b"UW3F", 1, 2
CAMERA_INDEX = {"left": 0, "right": 1}
VIDEO_OPTIONS = ("enabled", "ack", "timings")
# A frame not acknowledged this long is taken as lost and the newest is sent anyway. The
# socket is reliable, so this only keeps a page that missed one from freezing for good.
ACK_TIMEOUT_S = 2.0
_ACK_MAX_CHARS = 200  # a frame_ack is ~60 characters; longer text is not one


def pack_frame(frame: StreamFrame, timed: bool = False, relay_time: float | None = None) -> bytes:
    """The binary message of ``frame`` (docs/api.md); ``timed``: header version 2, which
    adds when the camera served the frame (NaN if it does not say) and when it arrived."""
    header = FRAME_HEADER.pack(
        FRAME_MAGIC,
        FRAME_VERSION_TIMED if timed else FRAME_VERSION,
        CAMERA_INDEX[frame.camera],
        0,
        frame.sequence & 0xFFFFFFFF,
        frame.capture_time,
        time.time() if relay_time is None else relay_time,
    )
    if timed:
        served = math.nan if frame.served_time is None else frame.served_time
        header += FRAME_TIMES.pack(served, frame.received_time)
    return header + frame.jpeg


def parse_frame_ack(text: str) -> tuple[str, int] | None:
    """(camera, sequence) of a well-formed ``frame_ack`` message, else None."""
    if len(text) > _ACK_MAX_CHARS or "frame_ack" not in text:
        return None
    with contextlib.suppress(ValueError):
        data = json.loads(text)
        if isinstance(data, dict) and data.get("type") == "frame_ack":
            camera, sequence = data.get("camera"), data.get("sequence")
            if camera in CAMERA_INDEX and type(sequence) is int:
                return camera, sequence
    return None


def video_options(fields: dict) -> tuple[bool, bool | None, bool | None]:
    """(enabled, ack, timings) of a ``video`` message's fields; None: not given, unchanged.
    Raises ValueError for anything else."""
    enabled = fields.get("enabled")
    ack, timings = fields.get("ack"), fields.get("timings")
    if (
        not isinstance(enabled, bool)
        or not set(fields) <= set(VIDEO_OPTIONS)
        or any(v is not None and not isinstance(v, bool) for v in (ack, timings))
    ):
        raise ValueError(
            'video takes "enabled": true or false, and optionally "ack" and "timings"'
            " (true or false)"
        )
    return enabled, ack, timings


class VideoOut:
    """One client's camera frames. ``clock`` (monotonic s) times the acknowledgements;
    ages are wall-clock, against the frames' capture times."""

    def __init__(
        self, max_frame_age_s: float = 0.5, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.enabled = True
        self.acks = False  # the client acknowledges every frame (frame_ack)
        self.timed = False  # header version 2: the hop times up to the relay
        self.max_frame_age_s = max_frame_age_s
        self.clock = clock
        self.slots: dict[str, StreamFrame] = {}
        self.in_flight: dict[str, tuple[int, float]] = {}  # camera -> (sequence, sent at)
        self.sent = 0
        self.stale = 0  # dropped for age, never sent

    def configure(self, enabled: bool, acks: bool | None, timed: bool | None) -> None:
        self.enabled = enabled
        self.acks = self.acks if acks is None else acks
        self.timed = self.timed if timed is None else timed
        self.slots.clear()
        self.in_flight.clear()

    def describe(self) -> str:
        flags = [name for name, on in (("ack", self.acks), ("timings", self.timed)) if on]
        return f"video {'on' if self.enabled else 'off'}" + (
            f" ({', '.join(flags)})" if flags else ""
        )

    def offer(self, frame: StreamFrame) -> bool:
        """Into its camera's slot (replacing what was there); True when the sender should
        wake for it, False when it waits (video off, or its camera's last one unacked)."""
        if not self.enabled:
            return False
        self.slots[frame.camera] = frame
        return not (self.acks and frame.camera in self.in_flight)

    def acknowledge(self, camera: str, sequence: int) -> bool:
        """The client has the frame in flight on ``camera``: the next may go. False for
        any other frame (late, after the timeout, or never sent)."""
        sent = self.in_flight.get(camera)
        if sent is None or sent[0] != sequence:
            return False
        del self.in_flight[camera]
        return True

    def wait_limit(self) -> float | None:
        """How long the sender may sleep before an unacknowledged frame times out; None:
        as long as it likes. Frames already timed out are given up here."""
        now = self.clock()
        for camera, (_, at) in list(self.in_flight.items()):
            if now - at >= ACK_TIMEOUT_S:
                del self.in_flight[camera]  # lost: do not wait for it any longer
        if not (self.acks and self.in_flight):
            return None
        oldest = min(at for _, at in self.in_flight.values())
        return max(0.0, oldest + ACK_TIMEOUT_S - now)

    async def send(self, send_bytes: Callable[[bytes], Awaitable[None]]) -> None:
        """Send each slot's frame that may go now; each send is awaited."""
        for name in list(self.slots):
            if self.acks and not self._may_send(name):
                continue  # stays in its slot; a newer frame replaces it meanwhile
            frame = self.slots.pop(name, None)
            if frame is None or not self.enabled:
                continue
            if time.time() - frame.capture_time > self.max_frame_age_s:
                self.stale += 1
                continue
            if self.acks:  # before the send: an ack may come back while it is awaited
                self.in_flight[name] = (frame.sequence, self.clock())
            await send_bytes(pack_frame(frame, self.timed))
            self.sent += 1

    def _may_send(self, camera: str) -> bool:
        sent = self.in_flight.get(camera)
        if sent is None:
            return True
        if self.clock() - sent[1] < ACK_TIMEOUT_S:
            return False
        del self.in_flight[camera]  # lost (see wait_limit)
        return True
