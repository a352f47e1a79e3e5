"""The FastAPI application: REST under /api/v1, the WebSocket, and the page at /."""

from __future__ import annotations

import asyncio
import contextlib
import signal
from collections.abc import AsyncIterator
from pathlib import Path

from fastapi import FastAPI, WebSocket
from fastapi.staticfiles import StaticFiles

from . import errors, routes_command, routes_read, routes_trials
from .deps import Caller
from .guard import RequestGuard
from .headers import SecurityHeaders
from .security import Permission
from .station import Station
from .ws import Hub

API_PREFIX = "/api/v1"
FRONTEND_DIR = Path(__file__).resolve().parents[2] / "frontend"

DESCRIPTION = """The UW3 operator station: state, cameras, touch-based target estimation,
planning with a preview, assisted motion, tele-operation, stop and e-stop, and the control
lock. SI units (m, rad, s) unless a field says otherwise. Every request needs a bearer
token (this description too: GET /api/v1/openapi.json); stop and e-stop are accepted
from every role. See docs/api.md and docs/security.md."""


def create_app(station: Station) -> FastAPI:
    hub = Hub(station)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # SIGHUP reloads the tokens, in the event loop (never inside a signal handler).
        # Only a server's main thread can take signals; a test client runs elsewhere.
        with contextlib.suppress(ValueError, RuntimeError, NotImplementedError):
            asyncio.get_running_loop().add_signal_handler(signal.SIGHUP, station.reload_tokens)
        await hub.start()
        try:
            yield
        finally:
            await hub.stop()

    app = FastAPI(
        title="uw3-hil operator API",
        version="1.0",
        description=DESCRIPTION,
        lifespan=lifespan,
        # The schema is for callers with a token (below); no docs page, which would load
        # its scripts from a CDN at run time.
        openapi_url=None,
        docs_url=None,
        redoc_url=None,
    )
    app.state.station = station
    app.state.hub = hub
    errors.install(app)
    app.add_middleware(
        RequestGuard,
        station=station,
        max_body_bytes=station.config.max_body_bytes,
        api_prefix=API_PREFIX,
    )
    app.add_middleware(SecurityHeaders)

    @app.get(f"{API_PREFIX}/openapi.json", include_in_schema=False)
    def openapi(who: Caller) -> dict:
        station.require(who, Permission.READ, "reading the API description")
        return app.openapi()

    app.include_router(routes_read.public, prefix=API_PREFIX)
    app.include_router(routes_read.router, prefix=API_PREFIX)
    app.include_router(routes_command.router, prefix=API_PREFIX)
    app.include_router(routes_trials.router, prefix=API_PREFIX)

    @app.websocket(f"{API_PREFIX}/ws")
    async def websocket(ws: WebSocket) -> None:
        await hub.serve(ws)

    frontend = Path(station.config.frontend_dir or FRONTEND_DIR)
    if frontend.is_dir():
        app.mount("/", StaticFiles(directory=frontend, html=True), name="frontend")
    return app
