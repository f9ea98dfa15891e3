"""The HTTP API as one router: every resource of :mod:`service.routes` under ``/v1``,
and the text OpenAPI carries for what it has no place for (the pub/sub topics, the
WebSocket).  :func:`service.app.create_app` mounts it."""

from __future__ import annotations

from fastapi import APIRouter

from service.config import Settings
from service.routes import health, intersection, plans, states, vehicles, ws

__all__ = ["API_PREFIX", "api_router", "description"]

API_PREFIX = "/v1"

api_router = APIRouter()
for _module in (health, intersection, vehicles, plans, states, ws):
    api_router.include_router(_module.router)

_DESCRIPTION = """\
Vehicles report `VehicleState` messages (JSON, schema_version 1) over Zenoh
(`apg/{rsu_id}/state/{{vehicle_id}}`), Redis (stream `apg:{rsu_id}:state`, field
`data`) or `POST /v1/states`. Every tick ({hz:g} Hz) the RSU publishes each
CAV's `Advisory` on `apg/{rsu_id}/advisory/{{vehicle_id}}` and Redis channel
`apg:{rsu_id}:advisory:{{vehicle_id}}`, and the `Plan` on `apg/{rsu_id}/plan` and
Redis key `apg:{rsu_id}:plan` (history: stream `apg:{rsu_id}:plans`).

**WebSocket** `GET /v1/ws` (upgrade): every `Plan` as a JSON text message, as it is
made; with `?vehicle_id=ID` only that vehicle's `Advisory` messages. A client that
falls {ws_queue} messages behind is closed with code 1013. The `Plan` and `Advisory`
schemas are those of `GET /v1/plan`.
"""


def description(settings: Settings) -> str:
    """The API's description for the RSU ``settings`` configure."""
    return _DESCRIPTION.format(
        rsu_id=settings.rsu_id, hz=settings.tick.hz, ws_queue=settings.http.ws_queue
    )
