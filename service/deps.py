"""The API's dependencies: what a route needs, taken from the app it runs in.

The :class:`~service.rsu.Rsu` lives on ``app.state.rsu`` (put there by
:func:`service.app.create_app`, never a module global), so several RSUs may share a
process.  ``RsuDep`` works for HTTP routes and WebSockets alike.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Annotated

from fastapi import Depends, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.requests import HTTPConnection

from service.auth import OPEN, AuthError, Principal, Scope
from service.config import Settings
from service.rsu import Rsu

__all__ = ["AUTH_RESPONSES", "RsuDep", "SettingsDep", "authorize", "get_rsu", "get_settings",
           "require"]  # fmt: skip

_bearer = HTTPBearer(auto_error=False, description="A token of the RSU's --http-tokens-file")

AUTH_RESPONSES: dict[int | str, dict[str, str]] = {
    401: {"description": "no bearer token, or an unknown one (only with --http-tokens-file)"},
    403: {"description": "the token lacks the scope this needs (only with --http-tokens-file)"},
}


def get_rsu(connection: HTTPConnection) -> Rsu:
    """The RSU of the app serving this request or WebSocket."""
    rsu: Rsu = connection.app.state.rsu
    return rsu


def get_settings(rsu: Annotated[Rsu, Depends(get_rsu)]) -> Settings:
    """That RSU's settings."""
    return rsu.settings


RsuDep = Annotated[Rsu, Depends(get_rsu)]
SettingsDep = Annotated[Settings, Depends(get_settings)]


def authorize(rsu: Rsu, token: str | None, scope: Scope) -> Principal:
    """Who ``token`` is, if it may act in ``scope`` on ``rsu``: everyone when no token
    file is configured; else :class:`AuthError` (counted by status)."""
    if rsu.tokens is None:
        return OPEN
    try:
        return rsu.tokens.check(token, scope)
    except AuthError as exc:
        rsu.metrics.auth_failure(exc.status)
        raise


def require(scope: Scope) -> Callable[..., Awaitable[Principal]]:
    """A dependency: the request's principal, if its bearer token has ``scope``;
    else a 401 or 403 with a clear body."""

    async def principal(
        request: Request,
        creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
    ) -> Principal:
        try:
            return authorize(get_rsu(request), creds.credentials if creds else None, scope)
        except AuthError as exc:
            raise HTTPException(exc.status, exc.detail,
                                headers={"WWW-Authenticate": "Bearer"}) from None  # fmt: skip

    return principal
