"""``GET /v1/health``: liveness and every running figure of the RSU."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict, Field

from service.bus import BusStats
from service.deps import RsuDep
from service.metrics import Metrics

__all__ = ["BusCounts", "Health", "health", "router"]

router = APIRouter()


class BusCounts(BaseModel):
    """One transport's own counters (``service.bus.BusStats``)."""

    model_config = ConfigDict(frozen=True)

    states_received: int = Field(description="state payloads that reached it, dropped included")
    states_dropped: int = Field(description="state payloads its full inbox dropped, oldest first")
    advisories_sent: int
    plans_sent: int
    errors: int = Field(description="failed sends, read retries and handler exceptions")

    @classmethod
    def of(cls, stats: BusStats) -> BusCounts:
        return cls(
            states_received=stats.states_received,
            states_dropped=stats.states_dropped,
            advisories_sent=stats.advisories_sent,
            plans_sent=stats.plans_sent,
            errors=stats.errors,
        )


class Health(BaseModel):
    model_config = ConfigDict(frozen=True)

    status: Literal["ok"] = "ok"
    rsu_id: str
    tick: int = Field(description="ticks run since start")
    uptime_s: float
    vehicles: int = Field(description="vehicles in the last tick's snapshot")
    vehicles_by_kind: dict[str, int] = Field(description="those vehicles by kind")
    transports: str = Field(description="the bus, e.g. zenoh+redis")
    overruns: int
    late_ticks: int
    skipped_slots: int = Field(description="tick slots that passed while a late tick ran")
    fallback_ticks: int = Field(description="ticks that sent fallback advisories, any cause")
    fallback_causes: dict[str, int] = Field(
        description="those ticks by cause: overrun, busy (the last solve still ran), "
        "infeasible, error"
    )
    deadline_margin_ms: float = Field(
        description="how long before the budget's end the planner is told to be done [ms]"
    )
    states_accepted: int
    rejects: dict[str, int] = Field(description="rejected messages by reason")
    states_received: int = Field(description="state payloads that reached a transport")
    states_dropped: int = Field(
        description="state payloads a transport's full inbox dropped before the registry saw them"
    )
    advisories: dict[str, int] = Field(description="advisories published, by mode")
    publish_errors: int = Field(description="advisories or plans a sink failed to send")
    bus: dict[str, BusCounts] = Field(description="each transport's own counters")
    ws_clients: int = Field(description="WebSocket clients connected")
    ws_dropped: int = Field(description="WebSocket clients dropped for falling behind")
    tick_ms_p50: float = Field(description="tick duration, median of the recent window [ms]")
    tick_ms_p99: float
    solve_ms_p50: float = Field(description="planner solve time, median of the recent window [ms]")
    solve_ms_p99: float
    trip_ms_p99: float = Field(
        description="the snapshot's way to the planner's process and the plan's way back, "
        "p99 of the recent window [ms]"
    )

    @classmethod
    def of(cls, rsu_id: str, transports: str, m: Metrics) -> Health:
        per_bus = m.bus_stats()
        total = m.bus_total()
        return cls(
            rsu_id=rsu_id,
            tick=m.ticks,
            uptime_s=m.uptime_s,
            vehicles=sum(m.vehicles.values()),
            vehicles_by_kind=dict(m.vehicles),
            transports=transports,
            overruns=m.overruns,
            late_ticks=m.late_ticks,
            skipped_slots=m.skipped_slots,
            fallback_ticks=m.fallback_ticks,
            fallback_causes=dict(m.fallback_causes),
            deadline_margin_ms=1e3 * m.deadline_margin_s,
            states_accepted=m.states_accepted,
            rejects=dict(m.rejects),
            states_received=total.states_received,
            states_dropped=total.states_dropped,
            advisories=dict(m.advisories),
            publish_errors=m.publish_errors,
            bus={name: BusCounts.of(stats) for name, stats in per_bus.items()},
            ws_clients=m.ws_clients,
            ws_dropped=m.ws_dropped,
            tick_ms_p50=m.percentile("tick_ms", 50),
            tick_ms_p99=m.percentile("tick_ms", 99),
            solve_ms_p50=m.percentile("solve_ms", 50),
            solve_ms_p99=m.percentile("solve_ms", 99),
            trip_ms_p99=m.percentile("trip_ms", 99),
        )


@router.get("/health", response_model=Health, summary="Liveness and running figures")
async def health(rsu: RsuDep) -> Health:
    return Health.of(rsu.settings.rsu_id, rsu.bus.name, rsu.metrics)
