"""``POST /v1/states``: vehicle states over HTTP, one or a batch, as a transport would
deliver them.

The body is read here, streamed and bounded (``--http-max-body-bytes``: a chunked
body with no ``Content-Length`` is cut off at the limit as well, not read to its end),
and decoded by the very decoder the buses use (:func:`service.messages.decode_states`),
so HTTP refuses exactly what Zenoh and Redis refuse: ``"5.0"`` or ``true`` for a
number, ``5.0`` for an integer, NaN, unknown fields.  A batch takes its good items
and reports each bad one; a single bad state is a 422 (413 when oversized: one state
is held to ``--max-message-bytes``, as on the buses).  A body that is one JWS
(``application/jose``) is one signed state, checked as the buses check it
(:meth:`service.rsu.Rsu.take`); with ``--signing-state-keys`` only such are taken.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request
from pydantic import BaseModel, Field

from service import messages as msg
from service import signing
from service.auth import Principal
from service.deps import AUTH_RESPONSES, RsuDep, require
from service.errors import Rejected

__all__ = ["StatesAccepted", "post_states", "read_body", "router"]

router = APIRouter()


class StatesAccepted(BaseModel):
    accepted: int
    rejected: list[dict[str, Any]] = Field(
        default_factory=list, description="per rejected item: index, reason, detail"
    )


async def read_body(request: Request, limit: int) -> bytes:
    """The request's body, read chunk by chunk; :class:`Rejected` ``oversized`` as soon
    as it passes ``limit`` bytes (the rest is never read)."""
    chunks: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise Rejected("oversized", f"body over {limit} bytes; the limit is {limit}")
        chunks.append(chunk)
    return b"".join(chunks)


_STATE = {"$ref": "#/components/schemas/VehicleState"}
_BODY = {
    "required": True,
    "content": {
        "application/json": {
            "schema": {
                "anyOf": [
                    _STATE,
                    {"type": "array", "items": _STATE, "maxItems": msg.MAX_BATCH_ITEMS},
                ],
                "title": "One state or a batch",
            }
        },
        "application/jose": {
            "schema": {
                "type": "string",
                "title": "One signed state",
                "description": "a VehicleState's JSON signed as a JWS compact serialization "
                "(alg EdDSA, kid the signer's key; service/signing.py)",
            }
        },
    },
}


@router.post(
    "/states",
    response_model=StatesAccepted,
    summary="Ingest one vehicle state or a batch",
    responses={
        422: {"description": "a malformed or rejected state, with its reason and detail"},
        413: {"description": "a body over the size limit, or a batch of too many items"},
        **AUTH_RESPONSES,
    },
    openapi_extra={"requestBody": _BODY},
)
async def post_states(
    request: Request, rsu: RsuDep, who: Annotated[Principal, Depends(require("vehicle"))]
) -> StatesAccepted:
    """A state the schema accepts can still be rejected by the registry (an old
    ``seq``, a position off every route of its intent): a single state is then a 422,
    a batch reports each rejected item and keeps the others. A vehicle's token posts
    its own vehicle's states only (another's is rejected as ``wrong_sender``)."""
    limit = rsu.settings.http.max_body_bytes
    own = None if who.may("admin") else who.vehicle_id  # a vehicle's token: its own id only
    try:
        raw = await read_body(request, limit)
        if signing.is_signed(raw.strip()):  # one signed state (a JWS: application/jose)
            rsu.take(raw.strip(), own)
            return StatesAccepted(accepted=1)
        single = raw.lstrip()[:1] == b"{"
        # one state is held to the buses' limit; a batch to the body's
        decoded = msg.decode_states(raw, max_bytes=rsu.settings.max_message_bytes if single
                                    else limit)  # fmt: skip
    except Rejected as exc:
        rsu.reject(exc)
        raise
    out = StatesAccepted(accepted=0)
    for k, item in enumerate(decoded):
        try:
            if isinstance(item, Rejected):
                raise item
            if rsu.state_keys is not None:
                raise Rejected("unsigned", "this RSU takes signed states only: send each as "
                               "a JWS (application/jose)", item.vehicle_id)  # fmt: skip
            rsu.accept(item, own)
            out.accepted += 1
        except Rejected as exc:
            rsu.reject(exc)
            if single:
                raise
            out.rejected.append({"index": k, "reason": exc.reason, "detail": exc.detail})
    return out
