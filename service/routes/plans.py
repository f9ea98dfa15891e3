"""``GET /v1/plan`` and ``GET /v1/plan/history``: the plans as they were published."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Query

from service import messages as msg
from service.deps import AUTH_RESPONSES, RsuDep, require
from service.errors import NoPlanYet

__all__ = ["plan", "plan_history", "router"]

router = APIRouter(dependencies=[Depends(require("read"))], responses=AUTH_RESPONSES)


@router.get("/plan", response_model=msg.Plan, summary="The current plan")
async def plan(rsu: RsuDep) -> msg.Plan:
    current = rsu.ticker.current
    if current is None:
        raise NoPlanYet()
    return current


@router.get("/plan/history", response_model=list[msg.Plan], summary="Recent plans, newest last")
async def plan_history(
    rsu: RsuDep, limit: Annotated[int, Query(ge=1, le=10_000)] = 10
) -> list[msg.Plan]:
    return list(rsu.ticker.history)[-limit:]
