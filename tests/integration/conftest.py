"""Real processes: `uw3hil bus` and `uw3hil emulator`, driven over the `remote` bus."""

from __future__ import annotations

import pytest

from rig.processes import remote_rig


@pytest.fixture
def rig():
    with remote_rig() as running:
        yield running


@pytest.fixture
def client(rig):
    client = rig.open_client()
    try:
        yield client
    finally:
        client.bus.shutdown()
