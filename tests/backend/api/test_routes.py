"""How the REST routes are declared: a command route is named by its command, so a
request refused before its handler runs is audited as that command whatever the handler
is called; every read route needs a token that may read, the health check none."""

from __future__ import annotations

import re

from fastapi.routing import APIRoute

from backend.api import routes_command, routes_read, routes_trials
from backend.api.station import COMMANDS


def routes(router) -> list[APIRoute]:
    return [r for r in router.routes if isinstance(r, APIRoute)]


def test_every_command_route_is_named_by_a_command_and_every_command_has_one() -> None:
    names = [r.name for r in routes(routes_command.router)]
    assert set(names) <= set(COMMANDS), set(names) - set(COMMANDS)
    assert set(COMMANDS) <= set(names), set(COMMANDS) - set(names)
    assert len(names) == len(set(names))


def checks(route: APIRoute) -> list[str]:
    """The permission checks among a route's dependencies (`deps.permission`)."""
    return [
        d.call.__qualname__
        for d in route.dependant.dependencies
        if d.call is not None and d.call.__qualname__.startswith("permission.")
    ]


def test_every_read_route_checks_a_permission_and_the_health_check_none() -> None:
    gets = [
        r
        for r in [*routes(routes_read.router), *routes(routes_trials.router)]
        if "GET" in r.methods
    ]
    assert len(gets) >= 10
    assert all(checks(r) for r in gets), [r.path for r in gets if not checks(r)]
    (health,) = routes(routes_read.public)
    assert health.path == "/health" and not checks(health)


def test_the_fault_codes_the_api_documents_are_the_codes_the_backend_latches() -> None:
    from pathlib import Path

    from backend.control.faults import FaultCode

    api = (Path(__file__).parents[3] / "docs" / "api.md").read_text(encoding="utf-8")
    table = api.split("| `fault_code` | latched when |", 1)[1].split("\n\n", 1)[0]
    documented = set(re.findall(r"^\| `([a-z_]+)` \|", table, re.M))
    assert documented == {code.value for code in FaultCode}


def test_the_openapi_document_describes_state_events_and_audit() -> None:
    from fastapi import FastAPI

    app = FastAPI()
    app.include_router(routes_read.router)
    schema = app.openapi()
    assert {"StateOut", "EventOut", "AuditEntryOut"} <= set(schema["components"]["schemas"])
    ok = schema["paths"]["/state"]["get"]["responses"]["200"]["content"]["application/json"]
    assert ok["schema"]["$ref"].endswith("/StateOut")
