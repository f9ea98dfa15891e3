"""``GET /metrics``: the RSU's figures in Prometheus's text format (the same object
``/v1/health`` reads, :class:`service.metrics.Metrics`)."""

from __future__ import annotations

from fastapi import APIRouter, Depends
from fastapi.responses import Response

from service.deps import AUTH_RESPONSES, RsuDep, require
from service.metrics import CONTENT_TYPE_LATEST

__all__ = ["metrics", "router"]

router = APIRouter()


@router.get(
    "/metrics",
    summary="Prometheus metrics",
    response_class=Response,
    dependencies=[Depends(require("read"))],
    responses=AUTH_RESPONSES,
)
async def metrics(rsu: RsuDep) -> Response:
    return Response(rsu.metrics.render(), media_type=CONTENT_TYPE_LATEST)
