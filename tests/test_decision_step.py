"""One decision step: the simulator's closed loop and the RSU's ticker turn a snapshot and
its plan into the same advisories, the braking fallback included."""

from __future__ import annotations

import asyncio
import dataclasses
import time
from collections.abc import Sequence

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from clients.scenario import sample_scenario
from clients.world import World, drivers_for, run_closed_loop
from service import messages as msg
from service.bus.memory import MemoryBus, MemoryHub
from service.metrics import Metrics
from service.ticker import Ticker
from service.worker import ThreadSolver
from solver.advice import AdviceConfig, constant_accel, decide, feasible
from solver.apg import APGPlanner
from solver.geometry import default_map
from solver.planning import Plan, VehicleSnapshot
from tests.helpers import case_18_stall

MAP = default_map()


class Fixed:
    """A fresh APG planner per call with no deadline (so both sides get the same plan);
    ``violation`` set: the plan is made infeasible by that residual."""

    def __init__(self, violation: float | None = None) -> None:
        self.violation = violation

    def plan(
        self, vehicles: Sequence[VehicleSnapshot], t_s: float, deadline_s: float | None = None
    ) -> Plan:
        plan = APGPlanner(MAP).plan(vehicles, 0.0)
        if self.violation is None:
            return plan
        result = dataclasses.replace(plan.result, max_violation=self.violation)
        return dataclasses.replace(plan, result=result)

    def reset(self) -> None:
        pass


class Snapshot:
    """The registry's one duty to the ticker: the tick's snapshot."""

    def __init__(self, snap: list[VehicleSnapshot]) -> None:
        self.snap = snap

    def snapshot(self, now_s: float | None = None) -> list[VehicleSnapshot]:
        return self.snap


def _ticker_advisories(snap: list[VehicleSnapshot], planner: Fixed) -> msg.Plan:
    async def one_tick() -> msg.Plan:
        bus = MemoryBus(MemoryHub(), "rsu1")
        await bus.start(lambda *_: None)
        ticker = Ticker(rsu_id="rsu1", imap=MAP, registry=Snapshot(snap),  # type: ignore[arg-type]
                        solver=ThreadSolver(planner), bus=bus, metrics=Metrics(),
                        budget_s=30.0)  # fmt: skip
        try:
            return await ticker.tick()
        finally:
            ticker.close()

    return asyncio.run(one_tick())


@pytest.mark.parametrize("violation", [None, 1e3], ids=["optimal", "fallback"])
@pytest.mark.parametrize("seed", [0, 3])
def test_the_simulator_and_the_ticker_advise_alike(violation: float | None, seed: int) -> None:
    scenario = sample_scenario(MAP, seed, penetration=0.5)
    world = World(MAP, scenario)
    for _ in range(5):  # a few steps in, so that speeds and accelerations differ
        world.step(np.full(world.n_vehicles, -0.5))
    inside, decision = world.advise(Fixed(violation))
    _, snap = world.snapshot()
    plan_msg = _ticker_advisories(snap, Fixed(violation))
    assert decision.mode == plan_msg.mode == ("optimal" if violation is None else "fallback")
    assert decision.cause == ("" if violation is None else "infeasible")
    connected = [v.vehicle_id for v in snap if v.kind != "hdv"]
    assert [a.vehicle_id for a in decision.advice] == connected
    assert [a.vehicle_id for a in plan_msg.advisories] == connected
    for sim, rsu in zip(decision.advice, plan_msg.advisories, strict=True):
        assert rsu.acceleration == sim.accel_mps2
        assert rsu.target_speed == sim.target_speed_mps
        assert tuple(rsu.planned_s) == sim.planned_s_m
        assert tuple(rsu.planned_v) == sim.planned_v_mps
        assert rsu.dt == sim.dt_s == (0.5 if violation is None else 0.1)
        assert rsu.mode == sim.mode
    # what the simulator's drivers are given is that advice, by the world's own index
    assert {int(inside[a.row]) for a in decision.advice} == {
        k for k in range(world.n_vehicles) if scenario.vehicles[k].kind != "hdv"
    } & {int(k) for k in inside}


def _snap() -> list[VehicleSnapshot]:
    s_n, w_e = MAP.route_index("S", "N"), MAP.route_index("W", "E")
    return [VehicleSnapshot("a", "cav", s_n, 60.0, 8.0, seq=7),
            VehicleSnapshot("h", "hdv", w_e, 60.0, 8.0),
            VehicleSnapshot("c", "chdv", w_e, 40.0, 8.0)]  # fmt: skip


def test_humans_get_no_advice_and_connected_ones_keep_their_state_seq() -> None:
    snap = _snap()
    d = decide(MAP, snap, APGPlanner(MAP).plan(snap, 0.0))
    assert d.mode == "optimal" and [a.vehicle_id for a in d.advice] == ["a", "c"]
    assert [a.state_seq for a in d.advice] == [7, None]
    assert [a.row for a in d.advice] == [0, 2]


def test_no_plan_or_an_infeasible_one_gives_the_braking_fallback() -> None:
    snap = _snap()
    plan = APGPlanner(MAP).plan(snap, 0.0)
    assert feasible(plan, 0.25)
    at = AdviceConfig(max_violation=plan.result.max_violation)
    bad = dataclasses.replace(plan, result=dataclasses.replace(plan.result, max_violation=0.3))
    refused = decide(MAP, snap, bad, config=AdviceConfig(max_violation=0.25))
    overrun = decide(MAP, snap, None, cause="overrun")
    assert (refused.cause, overrun.cause) == ("infeasible", "overrun")
    assert refused.advice == overrun.advice and refused.plan is None
    assert all(a.mode == "fallback" and a.dt_s == 0.1 for a in overrun.advice)
    assert decide(MAP, snap, plan, config=at).mode == "optimal"  # the bound is inclusive
    nan = dataclasses.replace(plan, accel=np.full_like(plan.accel, np.nan))
    assert decide(MAP, snap, nan).cause == "infeasible"


def test_a_plan_of_another_snapshot_is_refused_and_nobody_gets_nothing() -> None:
    snap = _snap()
    plan = APGPlanner(MAP).plan(snap, 0.0)
    with pytest.raises(ValueError, match="not the snapshot's"):
        decide(MAP, snap[:2], plan)
    empty = decide(MAP, [], None)
    assert empty.advice == () and empty.mode == "optimal"


@given(
    s=st.floats(0.0, 200.0),
    v=st.floats(0.0, 20.0),
    a=st.floats(-6.0, 2.0),
    dt=st.floats(0.01, 1.0),
    steps=st.integers(1, 20),
)
def test_a_constant_acceleration_profile_never_reverses(
    s: float, v: float, a: float, dt: float, steps: int
) -> None:
    s_plan, v_plan = constant_accel(s, v, a, dt, steps)
    assert len(s_plan) == len(v_plan) == steps
    assert all(x >= 0.0 for x in v_plan)
    assert all(
        later >= earlier - 1e-9 for earlier, later in zip((s, *s_plan[:-1]), s_plan, strict=True)
    )
    if a >= 0:
        assert v_plan[-1] == pytest.approx(v + a * dt * steps)


class Refused(Fixed):
    """Every plan infeasible, solved cheaply: the fallback every tick."""

    def plan(
        self, vehicles: Sequence[VehicleSnapshot], t_s: float, deadline_s: float | None = None
    ) -> Plan:
        plan = APGPlanner(MAP).plan(vehicles, 0.0)
        return dataclasses.replace(plan, result=dataclasses.replace(plan.result,
                                                                    max_violation=1.0))  # fmt: skip


def test_a_run_counts_the_ticks_whose_plan_the_decision_step_refused() -> None:
    sc = sample_scenario(MAP, 3, 3, penetration=1.0)
    every = run_closed_loop(MAP, sc, Refused(), drivers_for(sc, 3))
    assert every.rsu_ticks > 0 and every.fallback_ticks == every.rsu_ticks
    apg = run_closed_loop(MAP, sc, APGPlanner(MAP), drivers_for(sc, 3))
    assert 0 < apg.rsu_ticks and apg.fallback_ticks < apg.rsu_ticks / 10
    alone = run_closed_loop(MAP, sc, None, drivers_for(sc, 3))
    assert (alone.rsu_ticks, alone.fallback_ticks) == (0, 0)


def test_the_ticker_breaks_a_mutual_wait_it_has_watched_for_3_s() -> None:
    """The ticker keeps the crawl times between ticks: four CAVs crawling in the box
    (tests.helpers.case_18_stall) get their plan until they have crawled
    3 s, then the break, counted by cause."""
    snap = case_18_stall(MAP)
    skew = [0.0]  # the ticker's clock runs 1 s a tick ahead of the planner's

    async def ticks() -> tuple[list[str], Metrics]:
        bus = MemoryBus(MemoryHub(), "rsu1")
        await bus.start(lambda *_: None)
        metrics = Metrics()
        ticker = Ticker(rsu_id="rsu1", imap=MAP, registry=Snapshot(snap),  # type: ignore[arg-type]
                        solver=ThreadSolver(Fixed()), bus=bus, metrics=metrics, budget_s=30.0,
                        clock=lambda: time.monotonic() + skew[0])  # fmt: skip
        modes = []
        try:
            for _ in range(5):
                modes.append((await ticker.tick()).mode)
                skew[0] += 1.0
        finally:
            ticker.close()
        return modes, metrics

    modes, metrics = asyncio.run(ticks())
    assert modes[:3] == ["optimal"] * 3  # 0, 1, 2 s of crawling
    assert modes[3:] == ["fallback"] * 2
    assert metrics.fallback_causes == {"mutual_wait": 2}
