"""LatestFrame: one newest frame, sequences from 1, readers skip what they missed."""

from __future__ import annotations

import threading

import pytest

from emulator.video import LatestFrame


def test_sequence_counts_from_one_and_latest_is_newest() -> None:
    holder = LatestFrame()
    assert holder.latest() is None and holder.sequence == 0
    first = holder.publish(b"a", 10.0)
    second = holder.publish(b"b", 11.5)
    assert (first.sequence, second.sequence) == (1, 2)
    assert holder.latest() == second
    assert (second.jpeg, second.capture_time) == (b"b", 11.5)


def test_wait_newer_skips_to_the_newest_frame() -> None:
    holder = LatestFrame()
    for i in range(5):
        holder.publish(bytes([i]))
    frame = holder.wait_newer(1, timeout=0)
    assert frame is not None and frame.sequence == 5 and frame.jpeg == b"\x04"


def test_wait_newer_times_out_when_nothing_is_newer() -> None:
    holder = LatestFrame()
    holder.publish(b"x")
    assert holder.wait_newer(1, timeout=0.05) is None


def test_a_waiting_reader_wakes_on_publish_and_on_close() -> None:
    holder = LatestFrame()
    results = []
    readers = [
        threading.Thread(target=lambda: results.append(holder.wait_newer(0, timeout=5.0)))
        for _ in range(2)
    ]
    for reader in readers:
        reader.start()
    holder.publish(b"new")
    readers[0].join(3.0)
    readers[1].join(3.0)
    assert [f.jpeg for f in results] == [b"new", b"new"]

    waiting = threading.Thread(target=lambda: results.append(holder.wait_newer(1, timeout=5.0)))
    waiting.start()
    holder.close()
    waiting.join(3.0)
    assert not waiting.is_alive() and results[-1] is None
    assert holder.wait_newer(0, timeout=5.0) is None  # closed: no waiting at all


def test_publish_refuses_what_is_not_bytes() -> None:
    with pytest.raises(TypeError, match="bytes"):
        LatestFrame().publish("not bytes")  # type: ignore[arg-type]
