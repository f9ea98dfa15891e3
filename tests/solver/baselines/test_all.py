"""What every baseline planner keeps, written once for all seven (each method's own
rules are in its ``test_baseline_<name>.py``): the ``Planner`` protocol, whole plans
that are finite and within [-4, 2] m/s^2 on sampled snapshots, in closed loop and in odd
but legal states, and two CAVs on crossing paths that clear the box without colliding.

Not every method promises the same of its plans; what only some do is in the tables
below, and asserted for those."""

from __future__ import annotations

import numpy as np
import pytest

from clients.scenario import sample_scenario
from clients.world import drivers_for, run_closed_loop
from solver.geometry import default_map
from solver.planning import METHODS, Planner, make_planner
from tests.solver.baselines.helpers import Recorder, snap, snapshots, two_cavs_crossing

MAP = default_map()
BASELINES = tuple(m for m in METHODS if m != "apg")

# a human's row is the constant-speed prediction, all zeros (CGame instead plans the
# humans' rows as commands it takes them to follow)
HDV_AT_CONSTANT_SPEED = frozenset(BASELINES) - {"cgame"}
# the planned speeds stay within [0, 10] m/s (the others' profiles may leave it)
SPEEDS_WITHIN_LIMITS = frozenset({"pidm", "idfst", "mcts", "tsc"})

SN, WE = MAP.route_index("S", "N"), MAP.route_index("W", "E")
ZONE = int(MAP.conflicts.zones_for(SN, WE)[0])  # the one zone S->N and W->E share
STOP_SN, STOP_WE = MAP.paths[SN].stop_line_s, MAP.paths[WE].stop_line_s
# (S->N, W->E) starts [m] of two CAVs arriving at about the same time
CROSSINGS = {
    "level": (STOP_SN - 40.0, STOP_WE - 40.0),
    "w_1m_behind": (STOP_SN - 40.0, STOP_WE - 41.0),
    "level_to_the_crossing_point": (
        float(MAP.conflicts.zone_a_cp[ZONE]) - 55.0,
        float(MAP.conflicts.zone_b_cp[ZONE]) - 55.0,
    ),
    "level_to_the_zone": (
        float(MAP.conflicts.zone_a_in[ZONE]) - 50.0,
        float(MAP.conflicts.zone_b_in[ZONE]) - 50.0,
    ),
}


def assert_bounded(accel: np.ndarray, n: int) -> None:
    """A whole plan for ``n`` vehicles over the 8 steps, finite, within [-4, 2]."""
    assert accel.shape == (n, 8)
    assert np.all(np.isfinite(accel))
    assert np.all(accel >= -4.0) and np.all(accel <= 2.0)


@pytest.mark.parametrize("name", BASELINES)
def test_the_planner_meets_the_protocol(name: str) -> None:
    pl = make_planner(name, MAP)
    assert isinstance(pl, Planner)
    assert pl.plan([], 0.0).accel.shape == (0, 8)
    v = snap("a", "S-N", 40, 8)
    with pytest.raises(ValueError):
        pl.plan([v, v], 0.0)
    with pytest.raises(ValueError):
        pl.plan([snap("a", "S-N", 40, 8), snap("a", "W-E", 40, 8)], 0.0)


@pytest.mark.parametrize("penetration", [0.5, 1.0])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("name", BASELINES)
def test_sampled_snapshots_get_bounded_finite_plans(
    name: str, seed: int, penetration: float
) -> None:
    """One planner, the same seeded 8 vehicles approaching, at the stop line, inside
    the box."""
    sc = sample_scenario(MAP, seed, 8, penetration=penetration)
    pl = make_planner(name, MAP)
    for ahead in (0.0, 20.0, 40.0):
        vehicles = snapshots(sc, ahead)
        plan = pl.plan(vehicles, 0.0)
        assert_bounded(plan.accel, 8)
        if name in HDV_AT_CONSTANT_SPEED:
            hdv = [k for k, v in enumerate(vehicles) if v.kind == "hdv"]
            np.testing.assert_array_equal(plan.accel[hdv], 0.0)
        if name in SPEEDS_WITHIN_LIMITS:
            assert np.all(plan.v_mps >= -1e-9) and np.all(plan.v_mps <= 10.0 + 1e-9)


@pytest.mark.parametrize("penetration", [0.5, 1.0])
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("name", BASELINES)
def test_accelerations_are_finite_and_bounded_in_closed_loop(
    name: str, seed: int, penetration: float
) -> None:
    """Every tick of a seeded 8-vehicle run, the whole run (to the 40 s limit): a whole
    plan, finite, within [-4, 2]."""
    scenario = sample_scenario(MAP, seed, 8, penetration=penetration)
    rec = Recorder(make_planner(name, MAP))
    run_closed_loop(MAP, scenario, rec, drivers_for(scenario, seed))
    assert rec.plans
    for plan in rec.plans:
        assert_bounded(plan.accel, len(plan.vehicle_ids))
        if name in HDV_AT_CONSTANT_SPEED:
            hdv = np.array([k == "hdv" for k in plan.kinds], dtype=bool)
            assert np.all(plan.accel[hdv] == 0.0)


@pytest.mark.parametrize("name", BASELINES)
def test_odd_but_legal_states_get_finite_plans(name: str) -> None:
    """Stopped queues at the stop line, a vehicle over the speed limit, one past its
    path's end, a human past its stop line."""
    end = MAP.paths[WE].length_m
    vehicles = [
        snap("a", "S-N", STOP_SN - 1, 0.0),
        snap("b", "S-N", STOP_SN - 8, 0.0),
        snap("c", "E-W", STOP_SN - 20, 14.0),
        snap("d", "W-E", end + 2, 10.0),
        snap("e", "N-S", STOP_SN + 20, 3.0, "hdv"),
    ]
    plan = make_planner(name, MAP).plan(vehicles, 0.0)
    assert_bounded(plan.accel, 5)
    assert plan.accel[2, 0] < 0.0  # the speeder slows down first


@pytest.mark.parametrize("start", CROSSINGS)
@pytest.mark.parametrize("name", BASELINES)
def test_two_cavs_crossing_clear_without_collision(name: str, start: str) -> None:
    """S->N and W->E at 8 m/s, the same distance out (or 1 m apart): one waits its turn,
    and the one zone they share is never held by both."""
    res = two_cavs_crossing(make_planner(name, MAP), *CROSSINGS[start])
    assert res.success and not res.collided and res.cleared
    (event,) = res.pet
    assert event.pet_s > 0.0
