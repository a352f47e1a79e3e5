"""Shared fixtures: in-process buses on channels of their own, so tests never meet."""

from __future__ import annotations

import itertools

import can
import pytest

_channels = itertools.count()


@pytest.fixture
def virtual_pair():
    """Two python-can virtual buses on one fresh channel, shut down afterwards."""
    channel = f"test-{next(_channels)}"
    a = can.Bus(interface="virtual", channel=channel)
    b = can.Bus(interface="virtual", channel=channel)
    try:
        yield a, b
    finally:
        a.shutdown()
        b.shutdown()
