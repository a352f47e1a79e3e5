"""Trial fixtures: stores in tmp_path, a recorder on a fake clock, a paper-like data set,
and an operator station whose backend sits on a python-can virtual bus with nothing else
on it (the trial routes never need the arm)."""

from __future__ import annotations

import contextlib
import itertools
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.api.app import create_app
from backend.api.audit import AuditLog
from backend.api.security import TokenStore
from backend.api.station import Station
from backend.app import Backend
from backend.config import ApiConfig, ApiToken, BackendConfig, StreamsConfig
from backend.trials import Trial, TrialRecorder, TrialStore
from protocol.cameras import Cameras
from protocol.config import load_section
from tests.fakes import FakeClock

API = "/api/v1"
TOKENS = {
    "op": ("operator", "op-token-0123456789abcdef"),
    "viewer": ("viewer", "viewer-token-0123456789abcdef"),
    "system": ("system", "system-token-0123456789abcdef"),
}
T0 = 1_765_000_000.0  # an epoch start for constructed trials, s

# The paper's Table 3 means (s). The conventional total is the sum of its step means,
# 130.92 s: the printed 130.33 does not add up (see backend/trials/stats.py).
PAPER_MEANS = {
    "conventional": {"approaching": 32.41, "seizing": 17.93, "displacing": 80.58},
    "assisted": {"approaching": 26.38, "seizing": 10.46, "displacing": 64.75},
}
PAPER_REDUCTION_PCT = {"approaching": 18.62, "seizing": 41.69, "displacing": 19.64, "total": 22.41}
_channels = itertools.count()


def paper_like_trials(
    operators: tuple[str, ...] = ("A", "B"), sets: int = 6, seed: int = 52, spread: float = 0.25
) -> list[Trial]:
    """Two subjects x six sets in both modes, scattered around the paper's means (relative
    standard deviation ``spread``) and then shifted so that each mode's step means are
    exactly the paper's. The default seed gives p values near the paper's (0.021, 0.002,
    0.020 and 0.005 for its 0.019, 0.004, 0.008 and 0.002)."""
    rng = np.random.default_rng(seed)
    n = len(operators) * sets
    times: dict[str, dict[str, np.ndarray]] = {}
    for mode, means in PAPER_MEANS.items():
        times[mode] = {}
        for step, mean in means.items():
            values = mean * rng.normal(1.0, spread, n)
            times[mode][step] = values - values.mean() + mean
    trials = []
    start = T0
    for i, (operator, set_index) in enumerate(itertools.product(operators, range(1, sets + 1))):
        for mode in ("conventional", "assisted"):
            steps = {f"{s}_s": float(times[mode][s][i]) for s in PAPER_MEANS[mode]}
            total = sum(steps.values())
            trials.append(
                Trial(
                    operator,
                    set_index,
                    mode,
                    "import",
                    start,
                    "complete",
                    **steps,
                    ended_at=start + total,
                )
            )
            start += 600.0
    return trials


@pytest.fixture
def store(tmp_path: Path) -> Iterator[TrialStore]:
    store = TrialStore(tmp_path / "trials.sqlite3")
    yield store
    store.close()


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock(T0)


@pytest.fixture
def recorder(store: TrialStore, clock: FakeClock) -> TrialRecorder:
    return TrialRecorder(store, clock)


@pytest.fixture(scope="module")
def backend() -> Iterator[Backend]:
    """A backend that is never started: the station needs one, the trials need no arm."""
    bus = can.Bus(interface="virtual", channel=f"trials-{next(_channels)}")
    config = BackendConfig(streams=StreamsConfig(enabled=False))
    backend = Backend(bus, config, load_section("cameras", Cameras))
    yield backend
    bus.shutdown()


@dataclass
class Api:
    client: TestClient
    station: Station
    recorder: TrialRecorder

    def request(self, method: str, path: str, who: str | None = "op", **kw: Any) -> httpx.Response:
        headers = {"Authorization": f"Bearer {TOKENS[who][1]}"} if who else {}
        return self.client.request(method, API + path, headers=headers, **kw)

    def ok(self, method: str, path: str, who: str | None = "op", **kw: Any) -> Any:
        response = self.request(method, path, who, **kw)
        assert response.status_code == 200, (method, path, response.status_code, response.text)
        kind = response.headers["content-type"]
        return response.json() if kind.startswith("application/json") else response

    def audit(self) -> list[dict]:
        return self.station.audit.recent(1000)


@pytest.fixture
def make_api(tmp_path: Path, backend: Backend) -> Iterator[Callable[..., Api]]:
    """A station with a trial recorder on a store of the test's own."""
    with contextlib.ExitStack() as stack:
        count = itertools.count()

        def make(recording: bool = True) -> Api:
            directory = tmp_path / f"station-{next(count)}"
            directory.mkdir()
            tokens = [ApiToken(name=n, role=r, token=t) for n, (r, t) in TOKENS.items()]
            config = ApiConfig(tokens=tokens, audit_db=str(directory / "audit.sqlite3"))
            audit = AuditLog(config.audit_db)
            stack.callback(audit.close)
            store = TrialStore(directory / "trials.sqlite3")
            stack.callback(store.close)
            recorder = TrialRecorder(store)
            station = Station(
                backend,
                config,
                TokenStore.from_config(config),
                audit,
                trials=recorder if recording else None,
            )
            client = stack.enter_context(
                TestClient(create_app(station), raise_server_exceptions=False)
            )
            return Api(client, station, recorder)

        yield make


@pytest.fixture
def api(make_api: Callable[..., Api]) -> Api:
    return make_api()
