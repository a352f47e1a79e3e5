"""Shared route dependencies: the station, and who is calling."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from .security import Principal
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
