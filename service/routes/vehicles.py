"""``GET /v1/vehicles`` and ``GET /v1/vehicles/{vehicle_id}``: what the RSU knows of
each vehicle, its state extrapolated to now."""

from __future__ import annotations

import time

from fastapi import APIRouter, Depends
from pydantic import BaseModel, ConfigDict, Field

from service import messages as msg
from service.deps import AUTH_RESPONSES, RsuDep, require
from service.errors import UnknownVehicle
from service.registry import Registry, Tracked

__all__ = ["VehicleView", "router", "vehicle", "vehicles"]

router = APIRouter(dependencies=[Depends(require("read"))], responses=AUTH_RESPONSES)


class VehicleView(BaseModel):
    model_config = ConfigDict(frozen=True)

    vehicle_id: str
    kind: str
    route_id: str = Field(description="the map route the RSU matched it to")
    path_index: int
    s_m: float = Field(description="arc length along the path now [m]")
    v_mps: float = Field(description="speed now [m/s]")
    lateral_m: float = Field(description="offset from the path's centre line [m]")
    in_zone: bool = Field(description="inside the cooperation zone")
    exited: bool
    stale: bool = Field(description="not heard from for stale_after_s")
    quarantined_s: float = Field(
        description="seconds it stays held out of the plan for repeated implausible states "
        "(0: it is not)"
    )
    age_s: float = Field(description="time since its last state arrived [s]")
    state: msg.VehicleState = Field(description="the last state it sent")

    @classmethod
    def of(cls, registry: Registry, tr: Tracked) -> VehicleView:
        now = time.monotonic()
        s, v = tr.extrapolated(now)
        return cls(
            vehicle_id=tr.state.vehicle_id,
            kind=tr.state.kind,
            route_id=tr.route_id,
            path_index=tr.path_index,
            s_m=s,
            v_mps=v,
            lateral_m=tr.lateral_m,
            in_zone=tr.in_zone,
            exited=tr.exited,
            stale=registry.is_stale(tr, now),
            quarantined_s=max(registry.quarantined.get(tr.state.vehicle_id, now) - now, 0.0),
            age_s=now - tr.received_s,
            state=tr.state,
        )


@router.get("/vehicles", response_model=list[VehicleView], summary="Every known vehicle")
async def vehicles(rsu: RsuDep) -> list[VehicleView]:
    return [VehicleView.of(rsu.registry, tr) for tr in rsu.registry.vehicles()]


@router.get(
    "/vehicles/{vehicle_id}",
    response_model=VehicleView,
    summary="One vehicle",
    responses={404: {"description": "no vehicle of that id is known to this RSU"}},
)
async def vehicle(rsu: RsuDep, vehicle_id: str) -> VehicleView:
    tr = rsu.registry.get(vehicle_id)
    if tr is None:
        raise UnknownVehicle(vehicle_id)
    return VehicleView.of(rsu.registry, tr)
