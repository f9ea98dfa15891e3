"""The RSU as an ASGI app: :func:`create_app` and the one place HTTP status codes are
chosen.

``create_app(settings, bus, ...)`` builds the :class:`~service.rsu.Rsu` and a FastAPI
app whose lifespan starts it (the planner's worker, the bus, the ticker) and stops it
in reverse order; nothing connects at import time or in ``create_app`` itself.

Routes raise the service's errors; :func:`error_response` maps each to its status: a
rejected message is 422 (413 when oversized), an unknown vehicle 404, no plan yet 503.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles

from service import api
from service.bus import Bus
from service.config import Settings
from service.errors import NoPlanYet, Rejected, UnknownVehicle
from service.routes import metrics
from service.rsu import Rsu
from solver.geometry import IntersectionMap
from solver.planning import Planner

__all__ = ["STATIC", "create_app", "error_response"]

STATIC = Path(__file__).resolve().parent / "static"
"""The operator's page (``GET /``) and what it loads (``/static/...``): plain files, no
build step, nothing from elsewhere (``static/vendor`` holds uPlot, with its licence)."""


def create_app(
    settings: Settings,
    bus: Bus,
    *,
    imap: IntersectionMap | None = None,
    planner: Planner | None = None,
) -> FastAPI:
    """The RSU of ``settings`` on ``bus`` as an app (``planner``: see :class:`Rsu`)."""
    rsu = Rsu(settings, bus, imap=imap, planner=planner)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await rsu.start()
        try:
            yield
        finally:
            await rsu.stop()

    app = FastAPI(
        title="APG-RSU",
        version="1",
        summary="Adaptive Potential Game roadside unit: vehicle states in, advisories out",
        description=api.description(settings),
        lifespan=lifespan,
    )
    app.state.rsu = rsu
    _truthful_openapi(app, rsu)
    app.include_router(api.api_router, prefix=api.API_PREFIX)
    app.include_router(metrics.router)
    _dashboard(app)
    _install_handlers(app, max_body_bytes=settings.http.max_body_bytes)
    return app


def _dashboard(app: FastAPI) -> None:
    """The operator's page at ``/``.  The page is public, as the API's documentation
    is: every figure it shows comes from the API, with the reader's token."""

    @app.get("/", include_in_schema=False)
    async def page() -> FileResponse:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-cache"})

    app.mount("/static", StaticFiles(directory=STATIC), name="static")


def _truthful_openapi(app: FastAPI, rsu: Rsu) -> None:
    """The OpenAPI document declares the bearer scheme only while tokens are required:
    an RSU without a token file lets everyone in, and its document says so."""
    build = app.openapi

    def openapi() -> dict[str, Any]:
        schema = build()
        if rsu.tokens is None:
            schema.get("components", {}).pop("securitySchemes", None)
            for path in schema.get("paths", {}).values():
                for operation in path.values():
                    if isinstance(operation, dict):
                        operation.pop("security", None)
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


def error_response(exc: Exception) -> JSONResponse:
    """The response, status code included, for an error a route raised."""
    if isinstance(exc, Rejected):
        code = 413 if exc.reason == "oversized" else 422
        return JSONResponse({"detail": [{"reason": exc.reason, "msg": exc.detail}]}, code)
    if isinstance(exc, RequestValidationError):
        errors = [{"loc": list(e["loc"]), "msg": e["msg"], "type": e["type"]} for e in exc.errors()]
        return JSONResponse({"detail": errors}, 422)
    if isinstance(exc, UnknownVehicle):
        return JSONResponse({"detail": f"no vehicle {exc.args[0]!r} known"}, 404)
    if isinstance(exc, NoPlanYet):
        return JSONResponse({"detail": "no plan yet: the first tick has not run"}, 503)
    raise TypeError(f"no response for {type(exc).__name__}")  # not an error of the API


def _install_handlers(app: FastAPI, *, max_body_bytes: int) -> None:
    """Route every API error through :func:`error_response`; count the rejected ones."""

    async def handle(request: Request, exc: Exception) -> Response:
        return error_response(exc)

    for kind in (Rejected, UnknownVehicle, NoPlanYet):
        app.add_exception_handler(kind, handle)

    @app.exception_handler(RequestValidationError)
    async def invalid(request: Request, exc: RequestValidationError) -> Response:
        return error_response(exc)

    @app.middleware("http")
    async def limit_size(
        request: Request, call_next: Callable[[Request], Awaitable[Response]]
    ) -> Response:
        """A body declared over the limit is refused before it is read."""
        length = request.headers.get("content-length")
        if length is not None and length.isdigit() and int(length) > max_body_bytes:
            exc = Rejected("oversized", f"{length} bytes, limit {max_body_bytes}")
            rsu: Rsu = request.app.state.rsu
            rsu.reject(exc)
            return error_response(exc)
        return await call_next(request)
