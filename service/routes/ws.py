"""``WS /v1/ws``: every plan as it is published, or one vehicle's advisories.

The client's messages come from the RSU's :class:`~service.hub.WebSocketHub`, a sink
of the tick like the buses; this endpoint only pumps its queue.  A client that does not
read is dropped however it stops: its queue fills (it fell ``http.ws_queue`` messages
behind), or one send to it does not complete within ``SEND_TIMEOUT_S`` (its socket
and the kernel's buffers are full).  Either way it is counted (``ws_dropped``), sent a
close with code 1013 if that still goes through within ``CLOSE_TIMEOUT_S``, and let
go; the server then aborts the connection.
"""

from __future__ import annotations

import asyncio
import contextlib

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from service.auth import AuthError
from service.deps import RsuDep, authorize
from service.hub import DROPPED_CLOSE_CODE

__all__ = ["CLOSE_TIMEOUT_S", "SEND_TIMEOUT_S", "router", "ws"]

router = APIRouter()

SEND_TIMEOUT_S = 2.0
"""How long one message to a client may take to go out [s]."""
CLOSE_TIMEOUT_S = 1.0
"""How long the close of a dropped client may take [s]."""


@router.websocket("/ws")
async def ws(websocket: WebSocket, rsu: RsuDep, vehicle_id: str | None = None) -> None:
    """Every plan as it is made, or with ``?vehicle_id=`` that vehicle's advisories.
    A client that falls ``http.ws_queue`` messages behind, or does not take a message
    within 2 s, is dropped (close code 1013). With a token file, the client needs a
    ``read`` token, as ``Authorization: Bearer`` or ``?access_token=``; without one the
    handshake is refused (close code 1008 before accepting: an HTTP 403)."""
    header = websocket.headers.get("authorization", "")
    token = header[7:] if header[:7].lower() == "bearer " else None
    try:
        authorize(rsu, token or websocket.query_params.get("access_token"), "read")
    except AuthError as exc:
        await websocket.close(code=1008, reason=exc.detail[:120])
        return
    await websocket.accept()
    sub = rsu.hub.subscribe(vehicle_id)

    async def pump() -> None:
        while True:
            text = await sub.queue.get()
            await asyncio.wait_for(websocket.send_text(text), SEND_TIMEOUT_S)

    async def watch() -> None:
        # a client that goes (or a server shutting down) ends the stream even while no
        # message is due, e.g. for a vehicle that has left the plan
        while (await websocket.receive())["type"] != "websocket.disconnect":
            pass

    pumping = asyncio.ensure_future(pump())
    tasks = {pumping, asyncio.ensure_future(watch()), asyncio.ensure_future(sub.dropped.wait())}
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        stuck = pumping.done() and isinstance(pumping.exception(), TimeoutError)
        if stuck or sub.dropped.is_set():
            rsu.hub.drop(sub)  # counted once: a full queue may have dropped it already
            with contextlib.suppress(Exception):
                await asyncio.wait_for(
                    websocket.close(code=DROPPED_CLOSE_CODE, reason="too slow: fell behind"),
                    CLOSE_TIMEOUT_S,
                )
    finally:
        rsu.hub.unsubscribe(sub)
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(
                asyncio.CancelledError, WebSocketDisconnect, RuntimeError, TimeoutError
            ):
                await task
