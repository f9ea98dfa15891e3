"""The CGame baseline: what makes it the APG's ablation — the same game as
``APGPlanner(use_shapley=False, use_bp=False)``, with the HDVs' rows taken as commands
they follow and preferences that never move (what every baseline keeps is in
``test_baselines.py``)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import pytest

from clients.scenario import sample_scenario
from solver.apg import APGPlanner
from solver.baselines.cgame import CgamePlanner
from solver.geometry import default_map
from solver.planning import Plan, VehicleSnapshot
from tests.solver.baselines.helpers import snap, snapshots

MAP = default_map()
PRIOR_ALPHA = [2.0, 1.0, 0.05]
PRIOR_BETA = 10.0


def advance(
    vehicles: Sequence[VehicleSnapshot], accel: np.ndarray, dt_s: float = 0.1
) -> list[VehicleSnapshot]:
    """Every vehicle driven ``dt_s`` at ``accel`` (speeds kept >= 0): the next snapshot."""
    out = []
    for v, a in zip(vehicles, accel, strict=True):
        v1 = max(v.v_mps + a * dt_s, 0.0)
        out.append(replace(v, s_m=v.s_m + 0.5 * (v.v_mps + v1) * dt_s, v_mps=v1, a_mps2=a))
    return out


def disobeyed(plan: Plan, vehicles: Sequence[VehicleSnapshot]) -> np.ndarray:
    """The CAVs apply their command; the humans do something else (-2 m/s^2 off it)."""
    hdv = np.array([v.kind != "cav" for v in vehicles])
    return np.where(hdv, np.clip(plan.first_accel - 2.0, -4.0, 2.0), plan.first_accel)


def test_all_cav_plans_equal_the_apg_without_shapley_and_bp() -> None:
    """CAVs only: the same problem from the same starts at every tick, so the same plan
    (the first tick, and the ticks after, each fed the same snapshot)."""
    vehicles = snapshots(sample_scenario(MAP, 3, 8))
    cg, apg = CgamePlanner(MAP), APGPlanner(MAP, use_shapley=False, use_bp=False)
    for tick in range(4):
        t_s = 0.1 * tick
        p, q = cg.plan(vehicles, t_s), apg.plan(vehicles, t_s)
        assert p.result.start == q.result.start
        np.testing.assert_allclose(p.accel, q.accel, rtol=0.0, atol=1e-9)
        np.testing.assert_allclose(p.result.objective, q.result.objective, rtol=1e-12)
        np.testing.assert_array_equal(p.phi, np.ones(8))
        np.testing.assert_array_equal(p.shapley, np.zeros(8))
        vehicles = advance(vehicles, p.first_accel)


def test_preferences_never_move_from_the_prior() -> None:
    """Humans that keep braking harder than planned: the APG re-estimates them, CGame
    keeps assuming the prior payoff for everyone."""
    vehicles = snapshots(sample_scenario(MAP, 5, 8, penetration=0.5))
    assert any(v.kind == "hdv" for v in vehicles)
    cg = CgamePlanner(MAP)
    for tick in range(5):
        p = cg.plan(vehicles, 0.1 * tick)
        np.testing.assert_array_equal(p.alpha, np.tile(PRIOR_ALPHA, (8, 1)))
        np.testing.assert_array_equal(p.beta, np.full(8, PRIOR_BETA))
        np.testing.assert_array_equal(p.phi, np.ones(8))
        vehicles = advance(vehicles, disobeyed(p, vehicles))


def test_hdv_rows_are_taken_as_commands_followed() -> None:
    """After a human ignored its row, CGame still takes its last command to be the row
    planned for it (the APG takes the acceleration observed); CGame is blind to kinds,
    so relabelling every vehicle a CAV changes none of its plans."""
    vehicles = snapshots(sample_scenario(MAP, 5, 8, penetration=0.5))
    hdv = np.array([v.kind == "hdv" for v in vehicles])
    cg, apg = CgamePlanner(MAP), APGPlanner(MAP, use_shapley=False, use_bp=False)
    blind = CgamePlanner(MAP)
    first = cg.plan(vehicles, 0.0)
    apg.plan(vehicles, 0.0)
    blind.plan([replace(v, kind="cav") for v in vehicles], 0.0)
    moved = advance(vehicles, disobeyed(first, vehicles))
    second = cg.plan(moved, 0.1)
    apg.plan(moved, 0.1)
    relabelled = blind.plan([replace(v, kind="cav") for v in moved], 0.1)
    assert cg.last_problem is not None and apg.last_problem is not None
    np.testing.assert_array_equal(cg.last_problem.a_prev, first.first_accel)
    observed = np.array([v.a_mps2 for v in moved])
    np.testing.assert_array_equal(apg.last_problem.a_prev[hdv], observed[hdv])
    np.testing.assert_array_equal(apg.last_problem.a_prev[~hdv], first.first_accel[~hdv])
    assert not np.allclose(observed[hdv], first.first_accel[hdv])
    np.testing.assert_array_equal(second.accel, relabelled.accel)


def test_a_deadline_already_passed_stops_the_solve_before_its_first_iteration() -> None:
    """The tick's deadline reaches the solver as the APG passes it: a deadline in the
    past still gives a whole plan, the one start returned without an iteration."""
    vehicles = [snap("s", "S-N", 80, 8), snap("e", "E-W", 80, 8), snap("n", "N-S", 78, 9)]
    free = CgamePlanner(MAP).plan(vehicles, 0.0)
    late = CgamePlanner(MAP).plan(vehicles, 0.0, deadline_s=time.monotonic() - 1.0)
    assert free.n_zone_pairs > 0 and late.accel.shape == free.accel.shape
    assert np.all(np.isfinite(late.accel))
    assert late.result.status == 2 and late.result.nit == 0
    assert free.result.nit > 1


def test_reset_forgets_the_last_plan() -> None:
    vehicles = snapshots(sample_scenario(MAP, 0, 4))
    cg = CgamePlanner(MAP)
    cg.plan(vehicles, 0.0)
    assert cg.plan(vehicles, 0.1).tick == 2
    cg.reset()
    again = cg.plan(vehicles, 0.0)
    assert again.tick == 1 and again.result.start == "free_flow"
    assert cg.plan([], 0.1).accel.shape == (0, 8)
    with pytest.raises(ValueError):
        cg.plan([vehicles[0], vehicles[0]], 0.2)
