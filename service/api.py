"""The RSU's HTTP and WebSocket API, and the process-wide wiring behind it.

``create_app(settings, bus, ...)`` builds a FastAPI app whose lifespan starts the
transports, the 10 Hz ticker and the once-a-second log line, and stops them in order;
nothing connects at import time.  Everything the endpoints read lives on one
:class:`Rsu` object kept in ``app.state.rsu``.

HTTP status codes are chosen in one place (:func:`_install_handlers`): a rejected
message is 422 (413 when oversized), an unknown vehicle 404, no plan yet 503.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Body, FastAPI, Query, Request, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field

from service import messages as msg
from service.bus import Bus
from service.config import Settings
from service.errors import Rejected
from service.metrics import CONTENT_TYPE_LATEST, Metrics
from service.registry import Registry, Tracked
from service.ticker import Ticker
from service.worker import PlannerFactory, ProcessSolver, Solver, ThreadSolver
from solver.geometry import IntersectionMap, default_map, load_map
from solver.planning import Planner

__all__ = ["NoPlanYet", "Rsu", "UnknownVehicle", "create_app"]

log = logging.getLogger("apg.rsu")

# OpenAPI has no place for a WebSocket or a pub/sub topic: the description says them
API_DESCRIPTION = """\
Vehicles report `VehicleState` messages (JSON, schema_version 1) over Zenoh
(`apg/{rsu_id}/state/{{vehicle_id}}`), Redis (stream `apg:{rsu_id}:state`, field
`data`) or `POST /v1/states`. Every tick (10 Hz by default) the RSU publishes each
CAV's `Advisory` on `apg/{rsu_id}/advisory/{{vehicle_id}}` and Redis channel
`apg:{rsu_id}:advisory:{{vehicle_id}}`, and the `Plan` on `apg/{rsu_id}/plan` and
Redis key `apg:{rsu_id}:plan` (history: stream `apg:{rsu_id}:plans`).

**WebSocket** `GET /v1/ws` (upgrade): every `Plan` as a JSON text message, as it is
made; with `?vehicle_id=ID` only that vehicle's `Advisory` messages. A client that
falls 32 messages behind is closed with code 1013. The `Plan` and `Advisory` schemas
are those of `GET /v1/plan`.
"""


class UnknownVehicle(LookupError):
    """No vehicle of that id is known to this RSU."""


class NoPlanYet(LookupError):
    """The RSU has not run its first tick."""


class Rsu:
    """One RSU's state: registry, ticker, metrics and the reject bookkeeping."""

    def __init__(
        self,
        settings: Settings,
        bus: Bus,
        *,
        imap: IntersectionMap | None = None,
        planner: Planner | None = None,
    ) -> None:
        self.settings = settings
        self.bus = bus
        self.imap = imap or (load_map(settings.map) if settings.map else default_map())
        self.metrics = Metrics()
        reg = settings.registry
        self.registry = Registry(
            self.imap,
            stale_after_s=reg.stale_after_s,
            max_lateral_m=reg.max_lateral_m,
            max_heading_error_rad=math.radians(reg.max_heading_error_deg),
        )
        tick = settings.tick
        period = tick.period_s
        budget = tick.solve_budget_ms / 1e3
        margin = tick.deadline_margin_ms
        if planner is None:
            # the ticker gives each solve its deadline (the budget less a return margin)
            path = str(settings.map) if settings.map else None
            self.solver: Solver = ProcessSolver(
                PlannerFactory(settings.planner, path), warmup_timeout_s=tick.warmup_timeout_s
            )
        else:
            self.solver = ThreadSolver(planner)
        self.ticker = Ticker(
            rsu_id=settings.rsu_id,
            imap=self.imap,
            registry=self.registry,
            solver=self.solver,
            bus=bus,
            metrics=self.metrics,
            period_s=period,
            budget_s=budget,
            plan_history=settings.plan_history,
            advisory_valid_s=tick.advisory_valid_s,
            max_violation=tick.max_violation,
            return_margin_s=None if margin is None else margin / 1e3,
        )
        self.started_s = time.monotonic()
        self.rejects: dict[str, int] = {}
        self.states_accepted = 0
        self._warned: dict[tuple[str, str], float] = {}

    # -- ingestion (every transport and POST /v1/states) ----------------------------
    def on_state(self, raw: bytes) -> None:
        """A raw state payload from a transport: decode, map-match, keep; a bad one is
        counted and logged (once per sender and reason per log interval), never raised."""
        try:
            self.accept(msg.decode_state(raw, max_bytes=self.settings.max_message_bytes))
        except Rejected as exc:
            self.reject(exc)

    def accept(self, state: msg.VehicleState) -> Tracked:
        tracked = self.registry.ingest(state)
        self.states_accepted += 1
        self.metrics.states.inc()
        return tracked

    def reject(self, exc: Rejected) -> None:
        self.rejects[exc.reason] = self.rejects.get(exc.reason, 0) + 1
        self.metrics.rejects.labels(exc.reason).inc()
        key = (exc.vehicle_id or "?", exc.reason)
        now = time.monotonic()
        if now - self._warned.get(key, -1e9) >= self.settings.log_interval_s:
            self._warned[key] = now
            log.warning("rejected a state from %s: %s", key[0], exc)

    # -- the background work ----------------------------------------------------------
    async def run(self, stop: asyncio.Event) -> None:
        await asyncio.gather(self.ticker.run(stop), self._housekeeping(stop))

    async def _housekeeping(self, stop: asyncio.Event) -> None:
        """Forget stale vehicles and log one line per interval."""
        interval = self.settings.log_interval_s
        last_ticks, last_t = 0, time.monotonic()
        while not stop.is_set():
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), timeout=interval)
            self.registry.prune()
            now = time.monotonic()
            st = self.ticker.stats
            rate = (st.ticks - last_ticks) / max(now - last_t, 1e-9)
            last_ticks, last_t = st.ticks, now
            solve = np.array(st.solve_ms) if st.solve_ms else np.zeros(1)
            log.info(
                "tick %.1f Hz, %d vehicles, solve p50 %.1f ms p99 %.1f ms, overruns %d, "
                "states %d, rejects %s",
                rate, len(self.registry.snapshot()), float(np.percentile(solve, 50)),
                float(np.percentile(solve, 99)), st.overruns, self.states_accepted,
                dict(sorted(self.rejects.items())) or 0,
            )  # fmt: skip


# -- response models (they document the API in OpenAPI) -------------------------------
class Health(BaseModel):
    model_config = ConfigDict(frozen=True)

    status: Literal["ok"] = "ok"
    rsu_id: str
    tick: int = Field(description="ticks run since start")
    uptime_s: float
    vehicles: int = Field(description="vehicles in the current snapshot")
    transports: str = Field(description="the bus, e.g. zenoh+redis")
    overruns: int
    late_ticks: int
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
    tick_ms_p50: float = Field(description="tick duration, median of the last 6000 [ms]")
    tick_ms_p99: float
    solve_ms_p50: float = Field(description="planner solve time, median of the last 6000 [ms]")
    solve_ms_p99: float
    trip_ms_p99: float = Field(
        description="the snapshot's way to the planner's process and the plan's way back, "
        "p99 of the last 6000 [ms]"
    )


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
    age_s: float = Field(description="time since its last state arrived [s]")
    state: msg.VehicleState = Field(description="the last state it sent")


class StatesAccepted(BaseModel):
    accepted: int
    rejected: list[dict[str, Any]] = Field(
        default_factory=list, description="per rejected item: index, reason, detail"
    )


def _view(rsu: Rsu, tr: Tracked) -> VehicleView:
    now = time.monotonic()
    s, v = tr.extrapolated(now)
    return VehicleView(
        vehicle_id=tr.state.vehicle_id,
        kind=tr.state.kind,
        route_id=tr.route_id,
        path_index=tr.path_index,
        s_m=s,
        v_mps=v,
        lateral_m=tr.lateral_m,
        in_zone=tr.in_zone,
        exited=tr.exited,
        stale=rsu.registry.is_stale(tr, now),
        age_s=now - tr.received_s,
        state=tr.state,
    )


def _rsu(request: Request) -> Rsu:
    rsu: Rsu = request.app.state.rsu
    return rsu


router = APIRouter(prefix="/v1")


@router.get("/health", response_model=Health, summary="Liveness and running figures")
async def health(request: Request) -> Health:
    rsu = _rsu(request)
    st = rsu.ticker.stats
    return Health(
        rsu_id=rsu.settings.rsu_id,
        tick=st.ticks,
        uptime_s=time.monotonic() - rsu.started_s,
        vehicles=len(rsu.registry.snapshot()),
        transports=rsu.bus.name,
        overruns=st.overruns,
        late_ticks=st.late_ticks,
        fallback_ticks=st.fallback_ticks,
        fallback_causes=dict(st.fallback_causes),
        deadline_margin_ms=1e3 * rsu.ticker.margin_s,
        states_accepted=rsu.states_accepted,
        rejects=dict(rsu.rejects),
        tick_ms_p50=_pct(st.tick_ms, 50),
        tick_ms_p99=_pct(st.tick_ms, 99),
        solve_ms_p50=_pct(st.solve_ms, 50),
        solve_ms_p99=_pct(st.solve_ms, 99),
        trip_ms_p99=_pct(st.trip_ms, 99),
    )


def _pct(values: Any, q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if len(values) else 0.0


@router.get("/intersection", summary="The map as the RSU uses it")
async def intersection(request: Request) -> dict[str, Any]:
    """Legs, routes with a coarse polyline [m], conflict zones and lane-sharing pairs."""
    return _rsu(request).imap.to_dict()


@router.get("/vehicles", response_model=list[VehicleView], summary="Every known vehicle")
async def vehicles(request: Request) -> list[VehicleView]:
    rsu = _rsu(request)
    return [_view(rsu, tr) for tr in rsu.registry.vehicles()]


@router.get("/vehicles/{vehicle_id}", response_model=VehicleView, summary="One vehicle")
async def vehicle(request: Request, vehicle_id: str) -> VehicleView:
    rsu = _rsu(request)
    tr = rsu.registry.get(vehicle_id)
    if tr is None:
        raise UnknownVehicle(vehicle_id)
    return _view(rsu, tr)


@router.get("/plan", response_model=msg.Plan, summary="The current plan")
async def plan(request: Request) -> msg.Plan:
    current = _rsu(request).ticker.current
    if current is None:
        raise NoPlanYet()
    return current


@router.get("/plan/history", response_model=list[msg.Plan], summary="Recent plans, newest last")
async def plan_history(
    request: Request, limit: Annotated[int, Query(ge=1, le=10_000)] = 10
) -> list[msg.Plan]:
    history = _rsu(request).ticker.history
    return list(history)[-limit:]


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
    request: Request,
    body: Annotated[msg.VehicleState | list[msg.VehicleState], Body()],
) -> StatesAccepted:
    """A state the schema accepts can still be rejected by the registry (an old
    ``seq``, a position off every route of its intent): a single state is then a 422,
    a batch reports each rejected item and keeps the others."""
    rsu = _rsu(request)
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


@router.websocket("/ws")
async def ws(websocket: WebSocket, vehicle_id: str | None = None) -> None:
    """Every plan as it is made, or with ``?vehicle_id=`` that vehicle's advisories.
    A client that falls 32 messages behind is dropped (close code 1013)."""
    rsu: Rsu = websocket.app.state.rsu
    await websocket.accept()
    queue: asyncio.Queue[bytes] = asyncio.Queue(maxsize=rsu.settings.http.ws_queue)
    dropped = asyncio.Event()

    def on_plan(p: msg.Plan) -> None:
        if vehicle_id is None:
            payload = msg.encode(p)
        else:
            mine = [a for a in p.advisories if a.vehicle_id == vehicle_id]
            if not mine:
                return
            payload = msg.encode(mine[0])
        try:
            queue.put_nowait(payload)
        except asyncio.QueueFull:
            dropped.set()

    async def pump() -> None:
        while not dropped.is_set():
            payload = await queue.get()
            await websocket.send_text(payload.decode())
        await websocket.close(code=1013, reason="too slow: fell behind the plan stream")

    async def watch() -> None:
        # a client that goes (or a server shutting down) ends the stream even while no
        # message is due, e.g. for a vehicle that has left the plan
        while (await websocket.receive())["type"] != "websocket.disconnect":
            pass

    rsu.ticker.add_listener(on_plan)
    tasks = {asyncio.ensure_future(pump()), asyncio.ensure_future(watch())}
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        rsu.ticker.remove_listener(on_plan)
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, RuntimeError):
                await task


def _install_handlers(app: FastAPI) -> None:
    """Every HTTP status code of the API is chosen here."""

    @app.exception_handler(Rejected)
    async def rejected(request: Request, exc: Rejected) -> JSONResponse:
        code = 413 if exc.reason == "oversized" else 422
        return JSONResponse(
            {"detail": [{"reason": exc.reason, "msg": exc.detail}]}, status_code=code
        )

    @app.exception_handler(RequestValidationError)
    async def invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        rsu: Rsu = request.app.state.rsu
        if request.url.path.endswith("/states"):
            body = exc.body
            vid = body.get("vehicle_id") if isinstance(body, dict) else None
            detail = "; ".join(
                f"{'.'.join(str(x) for x in e['loc'][1:]) or 'body'}: {e['msg']}"
                for e in exc.errors()
            )
            rsu.reject(Rejected("invalid", detail, vid if isinstance(vid, str) else None))
        errors = [{"loc": list(e["loc"]), "msg": e["msg"], "type": e["type"]} for e in exc.errors()]
        return JSONResponse({"detail": errors}, status_code=422)

    @app.exception_handler(UnknownVehicle)
    async def unknown(request: Request, exc: UnknownVehicle) -> JSONResponse:
        return JSONResponse({"detail": f"no vehicle {exc.args[0]!r} known"}, status_code=404)

    @app.exception_handler(NoPlanYet)
    async def no_plan(request: Request, exc: NoPlanYet) -> JSONResponse:
        return JSONResponse({"detail": "no plan yet: the first tick has not run"}, 503)

    @app.middleware("http")
    async def limit_size(request: Request, call_next: Any) -> Response:
        length = request.headers.get("content-length")
        limit = request.app.state.rsu.settings.http.max_body_bytes
        if length is not None and length.isdigit() and int(length) > limit:
            rsu: Rsu = request.app.state.rsu
            exc = Rejected("oversized", f"{length} bytes, limit {limit}")
            rsu.reject(exc)
            return JSONResponse({"detail": [{"reason": exc.reason, "msg": exc.detail}]}, 413)
        response: Response = await call_next(request)
        return response


def create_app(
    settings: Settings,
    bus: Bus,
    *,
    imap: IntersectionMap | None = None,
    planner: Planner | None = None,
) -> FastAPI:
    """The RSU as an ASGI app: its lifespan starts ``bus`` and the ticker."""
    rsu = Rsu(settings, bus, imap=imap, planner=planner)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        stop = asyncio.Event()
        took = await asyncio.to_thread(rsu.solver.prepare)
        log.info("solver ready in %.1f s", took)
        await bus.start(rsu.on_state)
        task = asyncio.create_task(rsu.run(stop), name="apg-rsu")
        log.info("RSU %s up: bus %s, %.0f Hz, budget %.0f ms", settings.rsu_id, bus.name,
                 settings.tick.hz, settings.tick.solve_budget_ms)  # fmt: skip
        try:
            yield
        finally:
            stop.set()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            await bus.close()
            rsu.ticker.close()
            log.info("RSU %s stopped after %d ticks", settings.rsu_id, rsu.ticker.stats.ticks)

    app = FastAPI(
        title="APG-RSU",
        version="1",
        summary="Adaptive Potential Game roadside unit: vehicle states in, advisories out",
        description=API_DESCRIPTION.format(rsu_id=settings.rsu_id),
        lifespan=lifespan,
    )
    app.state.rsu = rsu
    app.include_router(router)

    @app.get("/metrics", summary="Prometheus metrics", response_class=Response)
    async def metrics() -> Response:
        return Response(rsu.metrics.render(), media_type=CONTENT_TYPE_LATEST)

    _install_handlers(app)
    return app
