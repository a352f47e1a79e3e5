"""Shared route dependencies: the station, and who is calling."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from .security import Permission, Principal
from .station import Station

_bearer = HTTPBearer(auto_error=False, description="a token of role viewer, operator or system")


def get_station(request: Request) -> Station:
    return request.app.state.station


def get_principal(
    station: Annotated[Station, Depends(get_station)],
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> Principal:
    return station.authenticate(credentials.credentials if credentials else None)


StationDep = Annotated[Station, Depends(get_station)]
Caller = Annotated[Principal, Depends(get_principal)]


def permission(needed: Permission) -> Any:
    """A dependency (for a router's or a route's ``dependencies``) that refuses a caller
    whose role lacks ``needed`` (403, saying what the role may do), before the handler."""

    def check(request: Request, station: StationDep, who: Caller) -> None:
        station.require(who, needed, f"{request.method} {request.url.path}")

    return Depends(check)
