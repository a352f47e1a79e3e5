"""Serving the API: the station assembled from the configuration, run by uvicorn."""

from __future__ import annotations

import logging

import uvicorn

from protocol.errors import ConfigError

from ..app import Backend
from ..config import ApiConfig
from ..trials import TrialRecorder, TrialStore
from .app import create_app
from .audit import AuditLog
from .security import TokenStore
from .station import Station

log = logging.getLogger("uw3hil.backend.api")

# The transport's own hard cap; messages between the API's limit (ws_max_message_bytes)
# and this get an `error` message, larger ones close that one connection (1009).
WS_TRANSPORT_MAX_BYTES = 64 * 1024
DAY_S = 86_400.0


def build_station(backend: Backend, api: ApiConfig) -> Station:
    tokens = TokenStore.from_config(api)
    if not len(tokens):
        raise ConfigError(
            "no API tokens configured: give [backend.api] tokens or tokens_file, or "
            'UW3HIL_BACKEND__API__TOKENS=\'[{name = "ann", role = "operator", token = "..."}]\''
            " (`uw3hil sim` makes them for a local run)"
        )
    trials = TrialRecorder(TrialStore(backend.config.trials.db))
    audit = AuditLog(api.audit_db)
    if api.audit_retention_days is not None:
        audit.prune(api.audit_retention_days * DAY_S)
    return Station(backend, api, tokens, audit, trials=trials)


def serve(station: Station) -> None:
    """Until SIGINT/SIGTERM (uvicorn handles both)."""
    api = station.config
    server = uvicorn.Server(
        uvicorn.Config(
            create_app(station),
            host=api.host,
            port=api.port,
            ws="websockets-sansio",
            ws_max_size=WS_TRANSPORT_MAX_BYTES,
            # Off: it would deflate every camera frame for every client (JPEG does not
            # compress; ~2 ms of the event loop per frame each), and queue the relay.
            ws_per_message_deflate=False,
            limit_concurrency=api.max_connections,
            log_level="warning",
            access_log=False,
        )
    )
    log.info(
        "operator station on http://%s:%d/ (API schema: /api/v1/openapi.json, with a token)",
        api.host,
        api.port,
    )
    server.run()
