"""Drivers: the Bayesian-game human model, car following, CAVs without advisories, and
the mixed-traffic sampler."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from clients.drivers import (
    ACTIONS,
    HDV_TYPES,
    TYPE_PRIOR,
    CavDriver,
    DriverParams,
    HdvDriver,
    bayesian_action,
    idm_accel,
    pure_nash,
)
from clients.scenario import Scenario, ScenarioVehicle, sample_scenario
from clients.world import World, drivers_for, run_closed_loop
from solver.apg import APGPlanner
from solver.geometry import default_map

MAP = default_map()


def test_pure_nash_of_hand_made_games() -> None:
    # prisoner's dilemma: (defect, defect) is the only equilibrium
    row = np.array([[3.0, 0.0], [5.0, 1.0]])
    assert pure_nash(row, row.T) == [(1, 1)]
    # coordination: both diagonal cells
    coord = np.array([[2.0, 0.0], [0.0, 1.0]])
    assert pure_nash(coord, coord) == [(0, 0), (1, 1)]
    # matching pennies: none
    pennies = np.array([[1.0, -1.0], [-1.0, 1.0]])
    assert pure_nash(pennies, -pennies) == []


def test_a_driver_on_a_free_road_accelerates() -> None:
    a, clear = bayesian_action(HDV_TYPES["normal"], 0.0, 6.0, 100.0, 0.0, 0.0, 1e6)
    assert a == ACTIONS.max() and clear


def test_the_way_is_clear_sooner_to_an_aggressive_driver() -> None:
    """The driver 25 m from the point at 8 m/s; the opponent 35 m away at 8 m/s (1.25 s
    behind), then 40 m away at 6 m/s (3.5 s behind)."""

    def clear(name: str, s_other_to_cp: float, v_other: float) -> bool:
        typ = HDV_TYPES[name]
        return bayesian_action(typ, 0.0, 8.0, 25.0, 0.0, v_other, s_other_to_cp)[1]

    assert clear("aggressive", 35.0, 8.0) and not clear("normal", 35.0, 8.0)
    assert clear("normal", 40.0, 6.0) and not clear("conservative", 40.0, 6.0)
    assert not clear("aggressive", 25.0, 8.0)  # arriving together is clear to no one


def test_conservative_drivers_yield_more_often_than_aggressive_ones() -> None:
    """The same encounters: the driver coming from the south at 8 m/s, 40 m up its
    approach, against a normal driver from the west at 8 m/s, started at five distances
    (arriving a little before to a little after it).  Only the first driver's type
    changes."""
    first, yields = {}, {}
    for name in ("aggressive", "normal", "conservative"):
        first[name] = yields[name] = 0
        for s_other in (25.0, 30.0, 32.0, 35.0, 45.0):
            sc = two("S-N", 40.0, 8.0, "W-E", s_other, 8.0, type_a=name)
            drivers = [
                HdvDriver(HDV_TYPES[v.driver_type or "normal"], np.random.default_rng([0, k]))
                for k, v in enumerate(sc.vehicles)
            ]
            res = run_closed_loop(MAP, sc, None, drivers, time_limit_s=30.0)
            assert res.success and len(res.pet) == 1
            first[name] += res.pet[0].first == 0
            yields[name] += drivers[0].yields
    # the aggressive driver forces its way where the others give way; the conservative
    # one lets the other go first where the others do not
    assert first["aggressive"] > first["normal"] > first["conservative"], first
    assert yields["aggressive"] < yields["conservative"], yields


def test_the_right_of_way_rule_never_lets_two_drivers_both_go() -> None:
    """Two moving drivers, or two stopped ones, on crossing paths: over a grid of
    positions and speeds at most one of them reads the way as its own."""
    from types import SimpleNamespace

    from clients.drivers import DriverParams, right_of_way

    prm = DriverParams()
    paths = np.array([MAP.route_index("S", "N"), MAP.route_index("W", "E")])
    both = 0
    for s0 in np.linspace(40.0, 80.0, 9):
        for s1 in np.linspace(40.0, 80.0, 9):
            for v0, v1 in ((8.0, 8.0), (3.0, 9.0), (0.0, 0.0)):
                traffic = SimpleNamespace(
                    imap=MAP, s=np.array([s0, s1]), v=np.array([v0, v1]), path_index=paths
                )
                stopped = np.array([1.0, 2.0]) if v0 == 0.0 else np.full(2, np.nan)
                for g0, g1 in ((0.8, 2.8), (2.4, 2.4)):
                    go0 = right_of_way(0, traffic, g0, stopped, prm)[0]
                    go1 = right_of_way(1, traffic, g1, stopped, prm)[0]
                    both += go0 and go1
    assert both == 0


def two(
    route_a: str,
    s_a: float,
    v_a: float,
    route_b: str,
    s_b: float,
    v_b: float,
    type_a: str = "normal",
) -> Scenario:
    def veh(k: int, route: str, s: float, v: float, typ: str) -> ScenarioVehicle:
        entry, _, exit_ = route.partition("-")
        return ScenarioVehicle(f"v{k}", "hdv", MAP.route_index(entry, exit_), s, v, typ)

    return Scenario(0, (veh(0, route_a, s_a, v_a, type_a), veh(1, route_b, s_b, v_b, "normal")))


def test_no_driver_rams_a_stopped_queue() -> None:
    """A follower at 10 m/s, 30 m behind a vehicle standing still in its lane."""
    sc = two("S-N", 60.0, 0.0, "S-N", 30.0, 10.0)
    world = World(MAP, sc)
    leader_stays = CavDriver(loss=1.0)  # never hears from an RSU; stands before the box
    follower = HdvDriver(HDV_TYPES["aggressive"], np.random.default_rng(0))
    for tick in range(150):
        a0 = min(leader_stays.act(0, world, None, tick), 0.0)
        world.step(np.array([a0, follower.act(1, world, None, tick)]))
    res = world.result()
    assert not res.collided
    assert world.v[1] < 0.5 and 0.5 < world.s[0] - world.s[1] - MAP.vehicle_length_m < 6.0


def test_a_cav_without_advisories_stops_before_its_zone() -> None:
    sc = two("S-N", 40.0, 8.0, "E-W", 0.0, 0.0)
    world = World(MAP, sc)
    cav = CavDriver(loss=1.0)
    for tick in range(250):
        world.step(np.array([cav.act(0, world, 1.0, tick), 0.0]))
    first_zone = min(
        MAP.conflicts.zone_a_in[r]
        for r in MAP.conflicts.zones_for(int(world.path_index[0]), int(world.path_index[1]))
    )
    assert world.v[0] == 0.0 and first_zone - 1.0 < world.s[0] < first_zone


def test_a_cav_applies_its_advisory_after_the_latency() -> None:
    sc = two("S-N", 40.0, 8.0, "E-W", 0.0, 0.0)
    world = World(MAP, sc)
    cav = CavDriver(latency_ticks=2, stale_ticks=5)
    got = [cav.act(0, world, 1.5 if tick == 0 else None, tick) for tick in range(4)]
    assert got[2] == 1.5 and got[3] == 1.5 and got[0] != 1.5


def test_the_sampler_mixes_traffic_reproducibly() -> None:
    for rate in (0.375, 0.5, 0.625, 0.75, 0.875, 1.0):
        a = sample_scenario(MAP, 11, penetration=rate)
        b = sample_scenario(MAP, 11, penetration=rate)
        assert a == b
        assert sum(v.kind == "cav" for v in a.vehicles) == round(rate * 8)
        assert all(v.driver_type in TYPE_PRIOR for v in a.vehicles if v.kind == "hdv")
        base = sample_scenario(MAP, 11)
        assert [(v.path_index, v.s_m, v.v_mps) for v in a.vehicles] == [
            (v.path_index, v.s_m, v.v_mps) for v in base.vehicles
        ]
    with pytest.raises(ValueError):
        sample_scenario(MAP, 0, penetration=1.5)


def test_types_are_drawn_with_the_prior() -> None:
    counts = dict.fromkeys(TYPE_PRIOR, 0)
    for seed in range(300):
        for v in sample_scenario(MAP, seed, penetration=0.0).vehicles:
            counts[v.driver_type] += 1
    total = sum(counts.values())
    for name, p in TYPE_PRIOR.items():
        assert counts[name] / total == pytest.approx(p, abs=0.03)


def test_a_mixed_case_runs_with_the_planner() -> None:
    sc = sample_scenario(MAP, 0, penetration=1.0)
    res = run_closed_loop(MAP, sc, APGPlanner(MAP), drivers_for(sc, 0))
    assert res.success and np.all(np.isfinite(res.delay_s))
    assert all(np.isfinite(e.pet_s) for e in res.pet)


def test_a_cav_told_to_accelerate_does_not_rear_end_the_human_ahead() -> None:
    """The RSU plans on its estimate of the human ahead; the car's own cruise control
    sees the real one standing still."""
    sc = two("S-N", 60.0, 0.0, "S-N", 30.0, 10.0)
    world = World(MAP, sc)
    cav = CavDriver()
    for tick in range(150):
        world.step(np.array([0.0, cav.act(1, world, 2.0, tick)]))
    assert not world.result().collided
    assert world.v[1] < 0.5 and world.s[0] - world.s[1] > MAP.vehicle_length_m
    # without its own layer the same advice drives it into the human: the RSU alone
    world = World(MAP, sc)
    bare = CavDriver(guarded=False)
    for tick in range(150):
        world.step(np.array([0.0, bare.act(1, world, 2.0, tick)]))
    assert world.result().collided


def test_the_all_way_stop_ticket_reach() -> None:
    """By default a vehicle standing anywhere at the head of its approach takes its place
    in the all-way-stop order (the model every committed result ran); with
    ``ticket_reach_m`` only one standing that close before its stop line does."""
    from types import SimpleNamespace

    from clients.drivers import DriverParams

    paths = np.array([MAP.route_index("S", "N"), MAP.route_index("W", "E")])
    line = MAP.paths[int(paths[1])].stop_line_s
    traffic = SimpleNamespace(
        imap=MAP, s=np.array([line - 30.0, line - 3.0]), v=np.zeros(2), path_index=paths
    )  # both stand: one 30 m before its line, one 3 m before
    rng = np.random.default_rng(0)
    anywhere = HdvDriver(HDV_TYPES["normal"], rng)._watch(traffic)
    assert np.all(np.isfinite(anywhere))
    at_line = HdvDriver(HDV_TYPES["normal"], rng, DriverParams(ticket_reach_m=5.0))._watch(traffic)
    assert np.isnan(at_line[0]) and np.isfinite(at_line[1])


def _old_idm_accel(
    v: float, v0: float, leader: tuple[float, float] | None, prm: DriverParams
) -> float:
    """``clients.drivers.idm_accel`` before the one IDM (solver.idm), verbatim."""
    a_max, b = prm.a_max_mps2, prm.comfort_decel_mps2
    free = a_max * (1.0 - (v / max(v0, 0.1)) ** 4)
    if leader is None:
        return free
    gap, v_lead = leader
    if gap <= 0.0:
        return prm.a_min_mps2
    want = prm.standstill_m + v * prm.headway_s + v * (v - v_lead) / (2.0 * math.sqrt(a_max * b))
    return max(free - a_max * (max(want, 0.0) / gap) ** 2, prm.a_min_mps2)


def test_car_following_computes_the_floats_it_computed_before() -> None:
    """The humans' and the CAVs' car following through the one IDM, scalar by scalar:
    free road, gaps at and below zero, tiny gaps, leaders receding fast enough that
    the whole desired gap is floored at zero, desired speeds below the 0.1 m/s floor."""
    rng = np.random.default_rng(0)
    for prm in (DriverParams(), CavDriver().params):
        for _ in range(6000):
            v = 0.0 if rng.random() < 0.05 else float(rng.uniform(0.0, 12.0))
            v0 = float(rng.choice([10.0, 8.0, 0.05, rng.uniform(0.0, 12.0)]))
            gap = float(rng.choice([0.0, -1.0, 1e-6, rng.uniform(0.0, 60.0)]))
            leader = None if rng.random() < 0.1 else (gap, float(rng.uniform(0.0, 40.0)))
            new, old = idm_accel(v, v0, leader, prm), _old_idm_accel(v, v0, leader, prm)
            assert new == old and type(new) is float, (v, v0, leader)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 15), st.floats(0.0, 150.0), st.floats(0.0, 10.0)),
                min_size=2, max_size=8),
       st.floats(-8.0, -3.0))  # fmt: skip
def test_a_cav_without_advice_gets_the_fleet_fallback_of_this_very_traffic(
    fleet: list[tuple[int, float, float]], a_min: float
) -> None:
    """The fleet's fallback is computed once per tick for every CAV without advice: each
    gets what the RSU's rule gives on the traffic it sees now, never a stale one."""
    from solver.fallback import stop_before_next_zone

    imap = MAP
    path = np.array([p for p, _, _ in fleet])
    s = np.array([x for _, x, _ in fleet])
    v = np.array([x for _, _, x in fleet])
    cav = CavDriver(params=DriverParams(headway_s=0.6, standstill_m=1.0, a_min_mps2=a_min))
    for shift in (0.0, 0.0, 0.7):  # the same tick twice, then the next
        kinds = ("cav",) * len(fleet)
        seen = SimpleNamespace(imap=imap, path_index=path, s=s + shift, v=v, kinds=kinds)
        want = stop_before_next_zone(imap, path, s + shift, v, a_min_mps2=a_min).accel
        got = [cav.fallback(k, seen) for k in range(len(fleet))]  # type: ignore[arg-type]
        assert got == [float(x) for x in want]
