"""CameraStream against real HTTP servers on loopback: the emulator's, and a quirky one."""

from __future__ import annotations

import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import ClassVar

import pytest

from backend.vision.stream import CameraStream, StreamFrame
from emulator.video import LatestFrame, MjpegServer
from tests.emulator.video.helpers import Producer, make_jpegs, wait_until

STALL_S = 0.5  # short, so that outages are quick to provoke; waits allow 4x and more


@pytest.fixture(scope="module")
def jpegs() -> list[bytes]:
    return make_jpegs(6)


@pytest.fixture
def source() -> LatestFrame:
    return LatestFrame()


@pytest.fixture
def producer(source, jpegs):
    made = Producer(source, jpegs, period=0.02).start()
    yield made
    made.stop()


@pytest.fixture
def server(source):
    srv = MjpegServer(cameras={"left": source}).start()
    yield srv
    srv.stop()


def open_stream(url: str, **kwargs) -> CameraStream:
    return CameraStream(url, "left", STALL_S, reconnect_s=0.05, max_backoff_s=0.4, **kwargs)


def test_frames_arrive_with_the_exact_bytes_and_headers(server, producer) -> None:
    got: list[StreamFrame] = []
    with open_stream(server.url("left"), listeners=[got.append]) as stream:
        assert wait_until(lambda: len(got) >= 20)
        assert stream.status == "live" and stream.last_error is None
        latest = stream.latest()
    for frame in got[:20]:
        published = producer.published[frame.sequence]
        assert frame.camera == "left"
        assert frame.jpeg == published.jpeg  # untouched bytes
        assert frame.capture_time == pytest.approx(published.capture_time, abs=1e-6)
        # The server's X-Served-Timestamp: after capture, before receipt (one clock).
        assert frame.served_time is not None
        assert frame.capture_time - 1e-6 <= frame.served_time <= frame.received_time
    sequences = [f.sequence for f in got]
    assert sequences == sorted(set(sequences))
    assert latest is not None and latest.sequence >= got[19].sequence


def test_wait_newer_hands_out_a_different_frame_or_none(server, producer) -> None:
    with open_stream(server.url("left")) as stream:
        first = stream.wait_newer(0, timeout=3.0)
        assert first is not None
        second = stream.wait_newer(first.sequence, timeout=3.0)
        assert second is not None and second.sequence > first.sequence
        producer.stop()
        quiet = stream.latest().sequence
        assert stream.wait_newer(quiet, timeout=0.1) is None
    assert stream.status == "closed"
    assert stream.wait_newer(quiet, timeout=3.0) is None  # closed: returns at once


def test_server_outage_stalls_then_recovers_on_the_same_port(source, producer) -> None:
    srv = MjpegServer(cameras={"left": source}).start()
    port = srv.port
    stream = open_stream(srv.url("left"))
    try:
        assert wait_until(lambda: stream.status == "live")
        srv.stop()
        assert wait_until(lambda: stream.status == "stalled", timeout=STALL_S + 2.0)
        assert stream.last_error is not None
        before = stream.frames_received
        assert wait_until(lambda: stream.reconnects >= 2)  # it keeps trying
        srv = MjpegServer(port=port, cameras={"left": source}).start()
        assert wait_until(lambda: stream.status == "live", timeout=5.0)
        assert stream.frames_received > before
    finally:
        stream.close()
        srv.stop()


def test_a_silent_open_connection_is_a_stall_and_is_reconnected(server, source, jpegs) -> None:
    producer = Producer(source, jpegs, period=0.02).start()
    stream = open_stream(server.url("left"))
    try:
        assert wait_until(lambda: stream.status == "live")
        producer.stop()  # the server stays up; frames just stop
        assert wait_until(lambda: stream.status == "stalled", timeout=STALL_S + 2.0)
        assert wait_until(lambda: stream.reconnects >= 1)
        assert "no frame" in (stream.last_error or "")
        producer = Producer(source, jpegs, period=0.02).start()
        assert wait_until(lambda: stream.status == "live", timeout=5.0)
    finally:
        producer.stop()
        stream.close()


def test_a_reader_held_up_hands_on_the_newest_frame_not_a_backlog(server, source, jpegs) -> None:
    """While a listener holds the reader up, frames pile up only in bounded buffers (the
    server's one part in flight, this reader's small receive buffer); when it is free it
    reads all that has arrived and hands on only the newest complete frame, then the
    newest the camera has. A reader that handled each buffered frame in turn would hand
    on several old ones."""
    count = 60
    held, release = threading.Event(), threading.Event()
    got: list[StreamFrame] = []

    def listener(frame: StreamFrame) -> None:
        got.append(frame)
        if len(got) == 1:
            held.set()
            release.wait(30.0)

    first = Producer(source, jpegs, period=0.01).start(limit=1)
    # A stall timeout longer than the hold: the hold is not an outage.
    with CameraStream(server.url("left"), "left", 30.0, listeners=[listener]) as stream:
        assert held.wait(10.0), "no first frame"
        assert first.join(5.0)
        producer = Producer(source, jpegs, period=0.01).start(limit=count)
        try:
            assert producer.join(timeout=20.0)
        finally:
            producer.stop()
        newest = source.sequence
        release.set()
        assert wait_until(lambda: got[-1].sequence == newest, timeout=10.0), got[-1].sequence
        after = got[1:]
        skipped = stream.frames_skipped
    # What was in the buffers comes as one frame, then the newest: two at most.
    assert len(after) <= 2, [f.sequence for f in after]
    assert skipped >= 1, "the reader handed on every buffered frame"


def test_a_failing_listener_never_stops_the_reader(server, producer) -> None:
    good: list[StreamFrame] = []

    def bad(frame: StreamFrame) -> None:
        raise RuntimeError("listener bug")

    with open_stream(server.url("left"), listeners=[bad, good.append]) as stream:
        assert wait_until(lambda: len(good) >= 10)
        assert stream.listener_errors >= 10 and stream.status == "live"


def test_an_http_error_is_reported_and_retried(server) -> None:
    with open_stream(f"http://127.0.0.1:{server.port}/cameras/nope.mjpg") as stream:
        assert wait_until(lambda: stream.reconnects >= 1)
        assert stream.status == "reconnecting"
        assert "404" in stream.last_error


def test_an_unreachable_camera_is_connecting_then_reconnecting() -> None:
    with open_stream("http://127.0.0.1:9/cameras/left.mjpg") as stream:  # discard port
        assert stream.status in ("connecting", "reconnecting")
        assert wait_until(lambda: stream.status == "reconnecting")
        assert stream.frames_received == 0


def test_bad_urls_are_refused() -> None:
    with pytest.raises(ValueError, match="http"):
        CameraStream("rtsp://camera/stream", "left")


class _ChunkedCamera(BaseHTTPRequestHandler):
    """An IP-camera-like stream: HTTP/1.1 chunked, quoted '--' boundary, no X- headers,
    no Content-Length, and chunk edges that fall anywhere inside the parts."""

    protocol_version = "HTTP/1.1"
    jpegs: ClassVar[list[bytes]] = []

    def log_message(self, *args: object) -> None:
        pass

    def do_GET(self) -> None:
        self.send_response(200)
        self.send_header("Content-Type", 'multipart/x-mixed-replace; boundary="--camframe"')
        self.send_header("Transfer-Encoding", "chunked")
        self.end_headers()
        data = b"".join(
            b"----camframe\r\nContent-Type: image/jpeg\r\n\r\n" + j + b"\r\n" for j in self.jpegs
        )
        data += b"----camframe\r\n"
        try:
            for at in range(0, len(data), 7919):  # a prime: edges land everywhere
                piece = data[at : at + 7919]
                self.wfile.write(f"{len(piece):x}\r\n".encode() + piece + b"\r\n")
            self.wfile.write(b"0\r\n\r\n")
        except OSError:
            pass


def test_a_chunked_stream_without_x_headers(jpegs) -> None:
    handler = type("Handler", (_ChunkedCamera,), {"jpegs": jpegs})
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    got: list[StreamFrame] = []
    url = f"http://127.0.0.1:{httpd.server_address[1]}/video"
    try:
        with open_stream(url, listeners=[got.append]):
            assert wait_until(lambda: len(got) >= len(jpegs))
    finally:
        httpd.shutdown()
        httpd.server_close()
    # The whole stream comes at once: the reader may pass over frames for newer ones, but
    # it hands on the last, and numbers each frame by its place in the stream.
    last = next(k for k, f in enumerate(got) if f.jpeg == jpegs[-1])
    first = got[: last + 1]
    assert [f.jpeg for f in first] == [jpegs[f.sequence - 1] for f in first]
    assert [f.sequence for f in first] == sorted({f.sequence for f in first})
    assert first[-1].sequence == len(jpegs)  # counted locally, the skipped ones too
    assert all(f.capture_time == f.received_time for f in first)  # stamped on receipt
    assert all(f.served_time is None for f in first)  # no X-Served-Timestamp either
