"""``GET /v1/intersection``: the map as the RSU uses it."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends

from service.deps import AUTH_RESPONSES, RsuDep, require

__all__ = ["intersection", "router"]

router = APIRouter(dependencies=[Depends(require("read"))], responses=AUTH_RESPONSES)


@router.get("/intersection", summary="The map as the RSU uses it")
async def intersection(rsu: RsuDep) -> dict[str, Any]:
    """Legs, routes with a coarse polyline [m], conflict zones and lane-sharing pairs."""
    return rsu.imap.to_dict()
