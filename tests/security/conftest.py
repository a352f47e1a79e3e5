"""The findings of the ship-LAN security review, each reproduced as a test.

The API's tests run against the same in-process rig as tests/backend/api (a real
emulator on a virtual channel, a real backend, the real FastAPI app): its fixtures are
shared from there, and the emulator's truth says whether the arm moved. The harness's
tests use the emulator's own fixtures.
"""

from tests.backend.api.conftest import api, make_api, make_rig, rig  # noqa: F401
from tests.emulator.conftest import harness, make_harness  # noqa: F401
from tests.emulator.test_harness import server  # noqa: F401 (the harness's HTTP server)
