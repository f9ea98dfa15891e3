"""``WS /v1/ws``: every plan as it is published, or one vehicle's advisories.

The client's messages come from the RSU's :class:`~service.hub.WebSocketHub`, a sink
of the tick like the buses; this endpoint only pumps its queue.
"""

from __future__ import annotations

import asyncio
import contextlib

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from service.deps import RsuDep
from service.hub import DROPPED_CLOSE_CODE

__all__ = ["router", "ws"]

router = APIRouter()


@router.websocket("/ws")
async def ws(websocket: WebSocket, rsu: RsuDep, vehicle_id: str | None = None) -> None:
    """Every plan as it is made, or with ``?vehicle_id=`` that vehicle's advisories.
    A client that falls ``http.ws_queue`` messages behind is dropped (close code 1013)."""
    await websocket.accept()
    sub = rsu.hub.subscribe(vehicle_id)

    async def pump() -> None:
        while not sub.dropped.is_set():
            text = await sub.queue.get()
            await websocket.send_text(text)
        await websocket.close(
            code=DROPPED_CLOSE_CODE, reason="too slow: fell behind the plan stream"
        )

    async def watch() -> None:
        # a client that goes (or a server shutting down) ends the stream even while no
        # message is due, e.g. for a vehicle that has left the plan
        while (await websocket.receive())["type"] != "websocket.disconnect":
            pass

    tasks = {asyncio.ensure_future(pump()), asyncio.ensure_future(watch())}
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        rsu.hub.unsubscribe(sub)
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, RuntimeError):
                await task
