"""`StopSignals`: a program's main thread learns of SIGINT / SIGTERM by polling a value
the handler sets, so a handler that runs in the middle of anything ends nothing badly."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import pytest

from protocol.signals import POLL_S, StopSignals


@pytest.fixture
def restore_handlers():
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    yield
    for sig, handler in saved.items():
        signal.signal(sig, handler)


def test_wait_times_out_without_a_signal_and_returns_once_one_came(restore_handlers):
    stop = StopSignals()
    assert stop.wait(timeout=0.05) is False
    assert not stop.stopped
    threading.Timer(0.1, os.kill, (os.getpid(), signal.SIGTERM)).start()
    started = time.monotonic()
    assert stop.wait(timeout=5.0) is True
    assert stop.received == signal.SIGTERM
    assert time.monotonic() - started < 5.0


def test_a_program_ends_on_a_storm_of_sigterms():
    program = textwrap.dedent(
        """
        from protocol.signals import StopSignals
        stop = StopSignals()
        print("ready", flush=True)
        stop.wait()
        print("ended", flush=True)
        """
    )
    child = subprocess.Popen([sys.executable, "-c", program], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
        for _ in range(50):
            child.send_signal(signal.SIGTERM)
        assert child.wait(timeout=10 * POLL_S + 5.0) == 0
        assert child.stdout.read().strip() == "ended"
    finally:
        if child.poll() is None:
            child.kill()
