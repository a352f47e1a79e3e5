"""MjpegServer over real loopback sockets, read by a strict independent client."""

from __future__ import annotations

import http.client
import itertools
import json
import re
import threading
import time

import cv2
import numpy as np
import pytest

from emulator.video import LatestFrame, MjpegServer

from .helpers import VGA, Producer, wait_until
from .mjpeg_client import PartReader

TIMESTAMP = re.compile(r"^\d+\.\d{6}$")


def get(port: int, path: str) -> tuple[int, dict[str, str], bytes]:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    try:
        conn.request("GET", path)
        response = conn.getresponse()
        return response.status, {k.lower(): v for k, v in response.getheaders()}, response.read()
    finally:
        conn.close()


def test_stream_parts_carry_headers_and_the_exact_published_bytes(server, producer) -> None:
    producer.start()
    reader = PartReader(server.port, "/cameras/left.mjpg")
    try:
        assert reader.status == 200
        assert reader.headers["content-type"] == "multipart/x-mixed-replace; boundary=uw3frame"
        sequences = []
        for _ in range(15):
            headers, body = reader.next_part()
            assert headers["content-type"] == "image/jpeg"
            assert int(headers["content-length"]) == len(body)
            assert TIMESTAMP.match(headers["x-timestamp"]), headers["x-timestamp"]
            sequence = int(headers["x-sequence"])
            published = producer.published[sequence]
            assert body == published.jpeg
            assert headers["x-timestamp"] == f"{published.capture_time:.6f}"
            # Served after capture, before it reached this reader: one host, one clock.
            assert TIMESTAMP.match(headers["x-served-timestamp"]), headers["x-served-timestamp"]
            served = float(headers["x-served-timestamp"])
            assert published.capture_time <= served <= time.time()
            image = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)
            assert image is not None and image.shape == (*VGA, 3)
            sequences.append(sequence)
        assert all(b > a for a, b in itertools.pairwise(sequences))
    finally:
        reader.close()


def test_snapshot_is_the_newest_frame_with_the_same_headers(server, source, jpegs) -> None:
    for jpeg in jpegs[:3]:
        newest = source.publish(jpeg, 1_700_000_000.25)
    status, headers, body = get(server.port, "/cameras/left.jpg")
    assert status == 200 and headers["content-type"] == "image/jpeg"
    assert body == newest.jpeg == jpegs[2]
    assert headers["x-sequence"] == "3"
    assert headers["x-timestamp"] == "1700000000.250000"


def test_snapshot_before_the_first_frame_is_503(server) -> None:
    status, _, body = get(server.port, "/cameras/left.jpg")
    assert status == 503 and b"no frame yet" in body


def test_listing_names_every_camera_with_its_urls() -> None:
    cams = {"left": LatestFrame(), "right": LatestFrame()}
    with MjpegServer(cameras=cams) as srv:
        status, headers, body = get(srv.port, "/cameras")
        base = f"http://127.0.0.1:{srv.port}/cameras"
    assert status == 200 and headers["content-type"] == "application/json"
    assert json.loads(body) == [
        {"name": n, "stream": f"{base}/{n}.mjpg", "snapshot": f"{base}/{n}.jpg"}
        for n in ("left", "right")
    ]


def test_anything_else_is_404_with_a_hint(server) -> None:
    for path in ("/", "/cameras/nope.mjpg", "/cameras/left.png", "/cameras/left.mjpg/x"):
        status, headers, body = get(server.port, path)
        assert status == 404, path
        assert headers["content-type"].startswith("text/plain")
        assert b"left" in body and b"/cameras" in body


def test_streams_beyond_the_limit_get_503_until_one_leaves(server, producer) -> None:
    producer.start()
    readers = [PartReader(server.port, "/cameras/left.mjpg") for _ in range(3)]
    try:
        assert [r.status for r in readers] == [200, 200, 200]
        refused = PartReader(server.port, "/cameras/left.mjpg")
        assert refused.status == 503 and b"limit" in refused.body()
        refused.close()
        readers.pop().close()
        assert wait_until(lambda: server.clients("left") == 2)
        again = PartReader(server.port, "/cameras/left.mjpg")
        readers.append(again)
        assert again.status == 200
        again.next_part()
    finally:
        for r in readers:
            r.close()


def test_a_slow_consumer_gets_only_the_newest_frames_and_slows_no_one(
    server, source, jpegs
) -> None:
    count, slow_reads = 300, 8
    producer = Producer(source, jpegs, period=0.01)
    # A small receive window, as a busy browser would have: little can queue in transit.
    slow = PartReader(server.port, "/cameras/left.mjpg", receive_buffer=16 * 1024)
    fast = PartReader(server.port, "/cameras/left.mjpg")
    fast_seen: list[int] = []
    slow_seen: list[int] = []

    def read_fast() -> None:
        while not fast_seen or fast_seen[-1] < count:
            fast_seen.append(int(fast.next_part()[0]["x-sequence"]))

    fast_thread = threading.Thread(target=read_fast, daemon=True)
    try:
        producer.start(limit=count)
        fast_thread.start()
        while len(slow_seen) < slow_reads:
            slow_seen.append(int(slow.next_part()[0]["x-sequence"]))
            time.sleep(0.25)  # the slow consumer's pace; nothing is timed
        assert producer.join(timeout=10.0), "the producer must finish regardless of readers"
        fast_thread.join(timeout=5.0)
    finally:
        producer.stop()
        slow.close()
        fast.close()
    assert len(producer.published) == count
    # The fast reader saw (nearly) every frame.
    assert len(set(fast_seen)) >= 0.9 * count, len(set(fast_seen))
    # The slow one got the few frames the socket buffers held (1, 2, 3, 4 here), then
    # only the newest ones, skipping the rest; a queueing server would give it 1 ... 8.
    gaps = [b - a for a, b in itertools.pairwise(slow_seen)]
    assert sum(g > 1 for g in gaps) >= 2, slow_seen
    assert slow_seen[-1] > 5 * slow_reads, slow_seen


def test_vanished_consumers_leave_the_server_serving_others(server, producer) -> None:
    producer.start()
    for i in range(10):  # half close politely, half reset the connection mid-stream
        gone = PartReader(server.port, "/cameras/left.mjpg")
        gone.next_part()
        gone.close(reset=i % 2 == 0)
        # The server notices at its next write or two; then the handler ends.
        assert wait_until(lambda: server.clients("left") == 0), "a gone client's handler ends"
    reader = PartReader(server.port, "/cameras/left.mjpg")
    try:
        first = int(reader.next_part()[0]["x-sequence"])
        later = [int(reader.next_part()[0]["x-sequence"]) for _ in range(10)]
        assert later[-1] > first
    finally:
        reader.close()


def test_stop_ends_open_streams_and_frees_the_port(source, producer) -> None:
    srv = MjpegServer(cameras={"left": source}).start()
    port = srv.port
    producer.start()
    reader = PartReader(port, "/cameras/left.mjpg")
    reader.next_part()
    srv.stop()
    with pytest.raises((AssertionError, OSError, ValueError)):
        for _ in range(1000):  # what was in flight may still arrive; then the stream ends
            reader.next_part()
    reader.close()
    producer.stop()  # so that the snapshot below has one newest frame to be
    again = MjpegServer(port=port, cameras={"left": source}).start()
    try:
        assert again.port == port
        status, _, body = get(port, "/cameras/left.jpg")
        assert status == 200 and body == source.latest().jpeg
    finally:
        again.stop()


def test_camera_names_must_be_url_safe() -> None:
    with pytest.raises(ValueError, match="camera name"):
        MjpegServer(cameras={"left cam": LatestFrame()})


def test_a_reader_that_pauses_gets_at_most_the_frame_in_flight_then_the_newest(
    source, jpegs
) -> None:
    """The writer waits until a part has left its send buffer before it takes the next
    frame, so a paused reader holds up one frame at most, however large the buffers: with
    this server's send buffer of ~15 frames a writer that only waited for buffer space
    would hand it a dozen old frames when it reads again."""
    count = 60
    srv = MjpegServer(cameras={"left": source}, send_buffer_bytes=256 * 1024).start()
    reader = PartReader(srv.port, "/cameras/left.mjpg", receive_buffer=16 * 1024)
    producer = Producer(source, jpegs, period=0.01)
    try:
        producer.start(limit=1)
        reader.next_part()  # streaming; now the reader stops reading
        producer = Producer(source, jpegs, period=0.01).start(limit=count)
        assert producer.join(timeout=20.0)
        newest = source.sequence
        assert newest == count + 1
        seen = [int(reader.next_part()[0]["x-sequence"])]
        while seen[-1] != newest:
            seen.append(int(reader.next_part()[0]["x-sequence"]))
    finally:
        producer.stop()
        reader.close()
        srv.stop()
    # What the reader had partly taken in when it paused (the part in flight), then the
    # newest: nothing that waited in a buffer behind it.
    assert len(seen) <= 2, seen


def test_a_frame_older_than_the_age_limit_is_not_streamed(source, jpegs) -> None:
    srv = MjpegServer(cameras={"left": source}, max_frame_age_s=0.5).start()
    reader: PartReader | None = None
    try:
        source.publish(jpegs[0], time.time() - 5.0)  # captured 5 s ago: too old to show
        reader = PartReader(srv.port, "/cameras/left.mjpg")
        assert wait_until(lambda: srv.stale_skipped == 1), "the stale frame was not skipped"
        fresh = source.publish(jpegs[1])
        headers, body = reader.next_part()
        assert int(headers["x-sequence"]) == fresh.sequence == 2
        assert body == jpegs[1]
        # A snapshot is "the newest frame" on request, however old: it says how old.
        source.publish(jpegs[2], time.time() - 5.0)
        status, snap_headers, snap = get(srv.port, "/cameras/left.jpg")
        assert status == 200 and snap == jpegs[2] and snap_headers["x-sequence"] == "3"
    finally:
        if reader is not None:
            reader.close()
        srv.stop()
