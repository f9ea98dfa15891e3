"""The API's dependencies: what a route needs, taken from the app it runs in.

The :class:`~service.rsu.Rsu` lives on ``app.state.rsu`` (put there by
:func:`service.app.create_app`, never a module global), so several RSUs may share a
process.  ``RsuDep`` works for HTTP routes and WebSockets alike.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends
from starlette.requests import HTTPConnection

from service.config import Settings
from service.rsu import Rsu

__all__ = ["RsuDep", "SettingsDep", "get_rsu", "get_settings"]


def get_rsu(connection: HTTPConnection) -> Rsu:
    """The RSU of the app serving this request or WebSocket."""
    rsu: Rsu = connection.app.state.rsu
    return rsu


def get_settings(rsu: Annotated[Rsu, Depends(get_rsu)]) -> Settings:
    """That RSU's settings."""
    return rsu.settings


RsuDep = Annotated[Rsu, Depends(get_rsu)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
