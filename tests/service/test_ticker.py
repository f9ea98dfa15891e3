"""The tick: budget and fallbacks, the learnt deadline margin, and one encoding of each
message for every sink."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from service import messages as msg
from service.bus import TransportError
from service.metrics import Metrics
from service.rsu import Rsu
from service.ticker import Ticker
from service.worker import ThreadSolver
from solver.apg import APGPlanner
from solver.fallback import stop_before_next_zone
from solver.planning import VehicleSnapshot
from tests.helpers import LatePlanner, SlowPlanner
from tests.service.conftest import MAP, S_N, W_E, crossing_pair_advisories

MemoryRsu = Callable[..., tuple[Rsu, Any]]


def test_the_fallback_stops_before_the_next_zone_unless_committed() -> None:
    fb = stop_before_next_zone(MAP, [S_N, W_E], [50.0, 50.0], [8.0, 8.0])
    assert not fb.committed.any() and np.all(fb.accel < 0)
    # braking at that rate from 8 m/s stops exactly at the stop point
    stop_at = 50.0 + 8.0**2 / (2 * -fb.accel[0])
    assert stop_at == pytest.approx(fb.stop_at_m[0])
    # 2 m before its zone at 10 m/s it cannot stop with 6 m/s^2: it goes on
    near = fb.stop_at_m[0] + 0.5 - 2.0
    fb2 = stop_before_next_zone(MAP, [S_N, W_E], [near, 50.0], [10.0, 8.0])
    assert fb2.committed[0] and fb2.accel[0] == 0.0 and not fb2.committed[1]


def test_a_planner_over_its_budget_yields_fallback_advisories(memory_rsu: MemoryRsu) -> None:
    rsu, hub = memory_rsu(thread_planner=SlowPlanner(MAP, 0.06), tick={"solve_budget_ms": 30.0})
    got = crossing_pair_advisories(rsu, hub, wanted=6)
    assert got and all(a.mode == "fallback" for a in got)
    assert all(a.acceleration < 0 for a in got)  # braking before the zone
    assert rsu.metrics.overruns >= len(got) - 1
    text = rsu.metrics.render().decode()
    assert "apg_overruns_total" in text and 'apg_fallback_ticks_total{cause="overrun"}' in text


def test_the_planner_gets_a_deadline_and_the_margin_learns_its_lateness(
    memory_rsu: MemoryRsu,
) -> None:
    """A planner that comes back 60 ms after its deadline (a 200 ms budget at 4 Hz, so
    the least margin is a fifth of it, 40 ms): the first plan misses the budget, then
    the margin grows past the lateness seen and the plans come in time again."""
    planner = LatePlanner(MAP, late_s=0.06)
    rsu, hub = memory_rsu(thread_planner=planner, tick={"hz": 4.0, "solve_budget_ms": 200.0})
    got = crossing_pair_advisories(rsu, hub, wanted=6)
    assert all(d is not None for d in planner.deadlines)
    assert rsu.ticker.return_margin_s == pytest.approx(0.04)
    assert 0.06 < rsu.ticker.margin_s <= 0.1  # learnt, and never more than half the budget
    assert rsu.metrics.deadline_margin_s == rsu.ticker.margin_s
    assert rsu.metrics.overruns <= 2  # the first plan (and the tick it kept busy)
    assert got[-1].mode == "optimal" and sum(a.mode == "optimal" for a in got) >= 3


def test_the_settings_set_the_margin_and_the_advisories_validity(memory_rsu: MemoryRsu) -> None:
    rsu, _ = memory_rsu(
        thread_planner=APGPlanner(MAP),
        tick={"deadline_margin_ms": 20.0, "advisory_valid_s": 1.5, "max_violation": 0.1},
    )
    assert rsu.ticker.return_margin_s == pytest.approx(0.02)
    assert rsu.ticker.advisory_valid_s == 1.5 and rsu.ticker.advice.max_violation == 0.1


class Recorder:
    """A sink that keeps what it was handed; ``fail`` makes every send raise, ``stall``
    (an event) makes every send wait for it, as a stopped server does."""

    def __init__(self, name: str, fail: bool = False, stall: asyncio.Event | None = None) -> None:
        self.name = name
        self.fail = fail
        self.stall = stall
        self.advisories: list[tuple[str, bytes]] = []
        self.plans: list[bytes] = []

    async def publish_advisory(self, vehicle_id: str, payload: bytes) -> None:
        if self.fail:
            raise TransportError(f"{self.name}: down")
        if self.stall is not None:
            await self.stall.wait()
        self.advisories.append((vehicle_id, payload))

    async def publish_plan(self, payload: bytes) -> None:
        if self.fail:
            raise TransportError(f"{self.name}: down")
        self.plans.append(payload)


class Snapshot:
    """The registry's duties to the ticker: the tick's snapshot, and each vehicle's
    tracked state (none here: no arrival times to time the waits by)."""

    def __init__(self, snap: list[VehicleSnapshot]) -> None:
        self.snap = snap

    def snapshot(self, now_s: float | None = None) -> list[VehicleSnapshot]:
        return self.snap

    def get(self, vehicle_id: str) -> None:
        return None


def _one_tick(*sinks: Recorder) -> tuple[msg.Plan, Metrics]:
    snap = [VehicleSnapshot("a", "cav", S_N, 60.0, 8.0, seq=3),
            VehicleSnapshot("c", "chdv", W_E, 55.0, 8.0, seq=9),
            VehicleSnapshot("h", "hdv", W_E, 40.0, 8.0)]  # fmt: skip
    metrics = Metrics()

    async def main() -> msg.Plan:
        ticker = Ticker(rsu_id="t1", imap=MAP, registry=Snapshot(snap),  # type: ignore[arg-type]
                        solver=ThreadSolver(APGPlanner(MAP)), bus=sinks[0], sinks=sinks[1:],
                        metrics=metrics, budget_s=30.0)  # fmt: skip
        try:
            plan = await ticker.tick()
            assert await ticker.flush()
            return plan
        finally:
            await ticker.aclose()

    return asyncio.run(main()), metrics


def test_each_message_is_encoded_once_and_every_sink_gets_the_same_bytes(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    calls: list[str] = []
    encode = msg.encode

    def counted(model: Any) -> bytes:
        calls.append(type(model).__name__)
        return encode(model)

    monkeypatch.setattr(msg, "encode", counted)
    bus, hub = Recorder("bus"), Recorder("ws")
    plan, metrics = _one_tick(bus, hub)
    assert sorted(calls) == ["Advisory", "Advisory", "Plan"]  # the CAV's, the CHDV's, the plan
    assert [vid for vid, _ in bus.advisories] == ["a", "c"]
    for (_, mine), (_, theirs) in zip(bus.advisories, hub.advisories, strict=True):
        assert mine is theirs  # the very same bytes
    assert bus.plans[0] is hub.plans[0] and msg.Plan.model_validate_json(bus.plans[0]) == plan
    assert metrics.advisories == {"optimal": 2} and metrics.ticks == 1
    assert metrics.vehicles == {"cav": 1, "hdv": 1, "chdv": 1}
    assert metrics.publish_errors == 0


def test_a_failing_sink_is_counted_and_the_others_still_get_theirs() -> None:
    down, hub = Recorder("bus", fail=True), Recorder("ws")
    _, metrics = _one_tick(down, hub)
    assert metrics.publish_errors == 3  # two advisories and the plan
    assert len(hub.advisories) == 2 and len(hub.plans) == 1


def test_a_stalled_sink_holds_up_neither_the_tick_nor_the_other_sinks() -> None:
    """One sink stops answering (as a SIGSTOPped Redis does) for 30 ticks: every tick
    still ends at once and the other sink gets every tick; the stalled one's outbox keeps
    the newest ticks and drops the oldest (counted, and health degraded by it); sends
    that outlast the timeout are counted as errors; once it answers again it sends what
    it holds, newest last."""
    snap = [VehicleSnapshot("a", "cav", S_N, 60.0, 8.0, seq=3)]
    metrics = Metrics()

    async def main() -> tuple[Recorder, Recorder]:
        stall = asyncio.Event()
        stuck, ok = Recorder("stuck", stall=stall), Recorder("ws")
        ticker = Ticker(rsu_id="t1", imap=MAP, registry=Snapshot(snap),  # type: ignore[arg-type]
                        solver=ThreadSolver(APGPlanner(MAP)), bus=stuck, sinks=(ok,),
                        metrics=metrics, budget_s=30.0, outbox_ticks=4,
                        send_timeout_s=0.5)  # fmt: skip
        try:
            for _ in range(30):
                await ticker.tick()
                await asyncio.sleep(0.01)
            assert len(ok.plans) == 30 and not stuck.plans  # all sent while the other hangs
            assert "stuck_publish_backlog" in metrics.degraded()
            await asyncio.sleep(0.6)  # the stuck send outlasts its 0.5 s, however fast the ticks
            stall.set()
            assert await ticker.flush()
        finally:
            await ticker.aclose()
        return stuck, ok

    stuck, _ = asyncio.run(main())
    ticks = [msg.Plan.model_validate_json(p).tick for p in stuck.plans]
    assert ticks == sorted(ticks) and ticks[-1] == 30  # in order, the newest sent
    dropped = metrics.publish_dropped["stuck"]
    assert dropped > 0 and len(ticks) <= 30 - dropped
    assert metrics.publish_errors >= 1  # the sends stuck past the timeout


def test_over_the_planned_cap_the_nearest_are_planned_and_the_rest_fall_back() -> None:
    """Twelve vehicles, a cap of four: the plan holds the four nearest the box, the
    others' CAVs get fallback advisories of their own in the same tick (braking before
    their zone), counted and marked in health."""
    box = MAP.paths[S_N].box_entry_s
    snap = [VehicleSnapshot(f"v{k:02d}", "cav", S_N if k % 2 else W_E, box - 10.0 - 9.0 * k,
                            8.0, seq=1) for k in range(12)]  # fmt: skip
    metrics = Metrics()
    sink = Recorder("bus")

    async def main() -> msg.Plan:
        ticker = Ticker(rsu_id="t1", imap=MAP, registry=Snapshot(snap),  # type: ignore[arg-type]
                        solver=ThreadSolver(APGPlanner(MAP)), bus=sink, metrics=metrics,
                        budget_s=30.0, max_planned=4)  # fmt: skip
        try:
            plan = await ticker.tick()
            assert await ticker.flush()
        finally:
            await ticker.aclose()
        return plan

    plan = asyncio.run(main())
    modes = {a.vehicle_id: a.mode for a in plan.advisories}
    assert set(modes) == {v.vehicle_id for v in snap}  # everyone is advised
    assert set(plan.phi) == {"v00", "v01", "v02", "v03"}  # the nearest four planned
    assert {k for k, m in modes.items() if m == "fallback"} == {f"v{k:02d}" for k in range(4, 12)}
    assert all(a.acceleration < 0 for a in plan.advisories if a.mode == "fallback")
    assert metrics.unplanned == 8 and metrics.unplanned_total == 8
    assert "over_capacity" in metrics.degraded()
    assert sum(metrics.vehicles.values()) == 12


def _ticks_on_events(notify_every_s: float | None, seconds: float, **kw: Any) -> Metrics:
    """An event-driven ticker (floor 10 Hz) run for ``seconds`` while something calls
    :meth:`Ticker.notify` every ``notify_every_s`` (None: never)."""
    snap = [VehicleSnapshot("a", "cav", S_N, 60.0, 8.0, seq=3)]
    metrics = Metrics()

    async def main() -> None:
        ticker = Ticker(rsu_id="t1", imap=MAP, registry=Snapshot(snap),  # type: ignore[arg-type]
                        solver=ThreadSolver(APGPlanner(MAP)), bus=Recorder("bus"),
                        metrics=metrics, period_s=0.1, budget_s=0.09, replan="event",
                        **kw)  # fmt: skip
        stop = asyncio.Event()
        task = asyncio.create_task(ticker.run(stop))
        loop = asyncio.get_running_loop()
        end = loop.time() + seconds
        while loop.time() < end:
            await asyncio.sleep(notify_every_s or (end - loop.time()))
            if notify_every_s is not None:
                ticker.notify()
        stop.set()
        await asyncio.wait_for(task, timeout=5.0)
        await ticker.aclose()

    asyncio.run(main())
    return metrics


def test_with_nothing_arriving_the_event_ticker_keeps_its_floor() -> None:
    """No fresh state in 0.55 s: the ticker still plans at its floor, once a period
    (ticks at 0, 0.1, ... 0.5 s), so fallbacks and staleness are noticed."""
    metrics = _ticks_on_events(None, 0.55)
    assert 4 <= metrics.ticks <= 7
    assert metrics.late_ticks == 0 and metrics.overruns == 0


def test_fresh_states_start_a_tick_and_the_rate_cap_holds() -> None:
    """States every 40 ms start a tick each (about 14 in 0.55 s, against 6 at the
    floor); states every millisecond are held to the 50 Hz cap (at most one tick per
    20 ms, and no tick stops the loop)."""
    paced = _ticks_on_events(0.04, 0.55)
    assert paced.ticks >= 10
    flooded = _ticks_on_events(0.001, 0.55, max_rate_hz=50.0)
    assert 10 <= flooded.ticks <= 0.55 * 50 + 2


def test_the_daemon_plans_on_events_when_told(memory_rsu: MemoryRsu) -> None:
    """``apg rsu --tick-replan event``: a state in the zone wakes its ticker, and the
    advisories answer each report of the crossing pair; periodic is the default (the
    game's learning is written for the 0.1 s step: docs/service.md)."""
    rsu, hub = memory_rsu(thread_planner=APGPlanner(MAP), tick={"replan": "event"})
    assert rsu.ticker.replan == "event" and rsu.ticker.min_gap_s == pytest.approx(0.02)
    got = crossing_pair_advisories(rsu, hub, wanted=6)
    assert [a.state_seq for a in got][:6] == sorted(a.state_seq for a in got[:6])
    assert all(a.mode == "optimal" for a in got[1:])
    default, _ = memory_rsu(thread_planner=APGPlanner(MAP))
    assert default.ticker.replan == "periodic"
