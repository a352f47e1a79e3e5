"""The ship-LAN security figures, for `uw3hil bench --only security` (docs/security.md).

On a rig of real processes (bus server, emulator, backend):

- ``api_ping_ms_p99_under_large_bodies``: the WebSocket ping round trip of a viewer, p99,
  while another client posts `LARGE_BODY_BYTES` unauthenticated bodies back to back (the
  station must refuse them from their headers, before reading them). The same viewer's
  p99 before the bodies, in the same run: ``api_ping_ms_p99_quiet``.
- ``audit_rows_lost_on_kill``: over `KILL_RUNS` runs, the backend is killed (SIGKILL, the
  whole process tree) right after `ACKED_COMMANDS` acknowledged teleop commands; the rows
  of acknowledged commands missing from the audit log afterwards, summed.
- ``unauth_control_paths``: every way in that changes something (each REST command route,
  the WebSocket, the harness's changing routes, the bus server), tried without a
  credential; how many did not refuse.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sqlite3
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import httpx
import numpy as np
from websockets.sync.client import connect

from protocol.messages import N_JOINTS

from ..processes import TOLERANT_SETTINGS, Rig, RigError, RigOptions, make_tokens, running_rig
from .cpu import process_tree

LARGE_BODY_BYTES = 12 * 1024 * 1024
PING_PERIOD_S = 0.05
PING_SECONDS = 10.0
KILL_RUNS = 20
ACKED_COMMANDS = 20
JOG = {"velocities_rad_s": [0.02] + [0.0] * (N_JOINTS - 1)}  # joint 1, slowly
REFUSED = (401, 403)


def security_figures() -> dict:
    tokens = make_tokens(("operator", "operator"), ("viewer", "viewer"))
    with tempfile.TemporaryDirectory(prefix="uw3hil-bench-security-") as workdir:
        options = RigOptions(
            backend=True, tokens=tokens, workdir=Path(workdir), settings=TOLERANT_SETTINGS
        )
        with running_rig(options) as rig:
            figures = _ping_figures(rig)
            figures["unauth_control_paths"] = _unauthenticated_ways_in(rig)
            figures |= _audit_figures(rig)
        figures["audit_record_us_p50"] = _audit_record_us(Path(workdir) / "bench-audit.sqlite3")
    return figures


def _audit_record_us(path: Path, rows: int = 2000) -> float:
    """The median time of one `AuditLog.record` on the caller's thread (the row queued
    for the writer, not yet on disk), µs."""
    from backend.api.audit import AuditLog
    from backend.api.security import Principal, Role

    audit, who, times = AuditLog(path), Principal("bench", Role.OPERATOR), []
    try:
        for i in range(rows):
            start = time.perf_counter()
            audit.record(who, "ws", "teleop", {"i": i}, "ok")
            times.append((time.perf_counter() - start) * 1e6)
    finally:
        audit.close()
    return round(float(np.median(times)), 1)


# -- the API's responsiveness under large unauthenticated bodies -----------------------------
def _ping_figures(rig: Rig) -> dict:
    quiet = _pings(rig, PING_SECONDS / 2)
    sent = {"bodies": 0}
    closing = threading.Event()
    poster = threading.Thread(target=_post_bodies, args=(rig, closing, sent), daemon=True)
    poster.start()
    try:
        loaded = _pings(rig, PING_SECONDS)
    finally:
        closing.set()
        poster.join(30.0)
    return {
        "api_ping_ms_p99_quiet": _p99(quiet),
        "api_ping_ms_p99_under_large_bodies": _p99(loaded),
        "api_large_bodies_sent": sent["bodies"],
    }


def _p99(samples: list[float]) -> float | None:
    return round(float(np.percentile(samples, 99)), 2) if samples else None


def _pings(rig: Rig, seconds: float) -> list[float]:
    """Ping round trips of one viewer over its WebSocket, ms."""
    token = rig.tokens["viewer"].token
    protocols = ["uw3hil.v1", f"bearer.{token}"]
    with connect(rig.ws_url(), subprotocols=protocols, max_size=None) as ws:
        ws.send(json.dumps({"type": "video", "enabled": False}))
        rtts: list[float] = []
        deadline = time.monotonic() + seconds
        n = 0
        while time.monotonic() < deadline:
            n += 1
            sent = time.monotonic()
            ws.send(json.dumps({"type": "ping", "t": n}))
            while True:
                message = ws.recv(timeout=10.0)
                if isinstance(message, str) and f'"t": {n}' in message and "pong" in message:
                    break
            rtts.append((time.monotonic() - sent) * 1000.0)
            time.sleep(PING_PERIOD_S)
    return rtts


def _post_bodies(rig: Rig, closing: threading.Event, sent: dict) -> None:
    body = b"{" + b" " * (LARGE_BODY_BYTES - 2) + b"}"
    headers = {"Content-Type": "application/json"}
    with httpx.Client(base_url=rig.api_url, timeout=30.0) as client:
        while not closing.is_set():
            with contextlib.suppress(httpx.HTTPError):
                client.post("/api/v1/teleop", content=body, headers=headers)
            sent["bodies"] += 1


# -- every way in, without a credential --------------------------------------------------------
def _unauthenticated_ways_in(rig: Rig) -> int:
    """How many ways in took a change without a credential."""
    opened = 0
    with httpx.Client(base_url=rig.api_url, timeout=10.0) as client:
        token = rig.tokens["viewer"].token
        schema = client.get("/api/v1/openapi.json", headers={"Authorization": f"Bearer {token}"})
        for path, item in schema.json()["paths"].items():
            for method in item:
                if method == "get":
                    continue  # reading; /health is meant to be open, and shows no arm state
                url = path.replace("{camera}", "left")
                answer = client.request(method.upper(), url, json={})
                opened += answer.status_code not in REFUSED
    try:
        with connect(rig.ws_url(), subprotocols=["uw3hil.v1"]) as ws:
            ws.recv(timeout=5.0)
            opened += 1  # a socket without a token was accepted
    except Exception:  # refused at the handshake, as it must be
        pass
    if rig.harness_url is not None:
        with httpx.Client(base_url=rig.harness_url, timeout=10.0) as harness:
            for method, path in (("POST", "/faults"), ("POST", "/reset"), ("DELETE", "/faults")):
                answer = harness.request(method, path, json={"spec": "stuck=3"})
                opened += answer.status_code not in REFUSED
    try:
        stranger = can.Bus(interface="remote", channel=rig.channel)  # no token in its path
        stranger.shutdown()
        opened += 1
    except AssertionError:  # the server's 401
        pass
    return opened


# -- acknowledged commands against kill -9 -----------------------------------------------------
def _audit_figures(rig: Rig) -> dict:
    lost = 0
    runs = 0
    audit = Path(rig.workdir or ".") / "audit.db"
    for _ in range(KILL_RUNS):
        with _restarted_backend(rig) as api:
            started = time.time()
            api.post("/api/v1/control/acquire")
            if not any(api.post("/api/v1/enable", json={}).status_code == 200 for _ in range(3)):
                continue  # a controller that would not enable: not a run (counted below)
            answers = [api.post("/api/v1/teleop", json=JOG) for _ in range(ACKED_COMMANDS)]
            acked = sum(answer.status_code == 200 for answer in answers)
            for pid in process_tree(rig.processes["backend"].pid):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
            rig.processes["backend"].wait()
        lost += max(0, acked - _teleop_rows(audit, started))
        runs += 1
    return {"audit_rows_lost_on_kill": lost, "audit_kill_runs": runs}


@contextlib.contextmanager
def _restarted_backend(rig: Rig) -> Iterator[httpx.Client]:
    if rig.processes["backend"].poll() is not None:
        rig.restart("backend")
    token = rig.tokens["operator"].token
    headers = {"Authorization": f"Bearer {token}"}
    with httpx.Client(base_url=rig.api_url, headers=headers, timeout=10.0) as api:
        deadline = time.monotonic() + 30.0
        while api.get("/api/v1/health").status_code != 200:
            if time.monotonic() > deadline:
                raise RigError("the restarted backend never saw the controller")
            time.sleep(0.1)
        yield api


def _teleop_rows(audit: Path, since: float) -> int:
    with contextlib.closing(sqlite3.connect(audit)) as db:
        query = "SELECT COUNT(*) FROM audit WHERE command = 'teleop' AND result = 'ok'"
        return db.execute(f"{query} AND time_epoch_s >= ?", (since,)).fetchone()[0]
