"""``POST /v1/states``: vehicle states over HTTP, one or a batch, as a transport would
deliver them."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body
from pydantic import BaseModel, Field

from service import messages as msg
from service.deps import RsuDep
from service.errors import Rejected

__all__ = ["StatesAccepted", "post_states", "router"]

router = APIRouter()


class StatesAccepted(BaseModel):
    accepted: int
    rejected: list[dict[str, Any]] = Field(
        default_factory=list, description="per rejected item: index, reason, detail"
    )


@router.post(
    "/states",
    response_model=StatesAccepted,
    summary="Ingest one vehicle state or a batch",
    responses={
        422: {"description": "a malformed state, with its field errors"},
        413: {"description": "a body over the size limit"},
    },
)
async def post_states(
    rsu: RsuDep,
    body: Annotated[msg.VehicleState | list[msg.VehicleState], Body()],
) -> StatesAccepted:
    """A state the schema accepts can still be rejected by the registry (an old
    ``seq``, a position off every route of its intent): a single state is then a 422,
    a batch reports each rejected item and keeps the others."""
    items = body if isinstance(body, list) else [body]
    out = StatesAccepted(accepted=0)
    for k, state in enumerate(items):
        try:
            rsu.accept(state)
            out.accepted += 1
        except Rejected as exc:
            rsu.reject(exc)
            if not isinstance(body, list):
                raise
            out.rejected.append({"index": k, "reason": exc.reason, "detail": exc.detail})
    return out
