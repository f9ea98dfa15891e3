"""The solver on seeded ticks of the paper's distribution, and SLSQP as its oracle."""

from __future__ import annotations

import numpy as np
import pytest

from bench.solver import Tick, collect_ticks
from solver.apg import PlannerConfig
from solver.geometry import default_map
from solver.model import free_flow_plan, rollout
from solver.optimize import (
    DEFAULT_METHOD,
    METHODS,
    ProjectedNewtonOptions,
    SlsqpOptions,
    minimize,
    solve_multistart,
)
from solver.problem import Params, build_problem, zone_clearance

MAP = default_map()
TOL = 0.05  # m or m/s: the 1 m zone margin absorbs it


@pytest.fixture(scope="module")
def ticks() -> list[Tick]:
    """Interacting ticks of receding-horizon runs: 8 vehicles 30-50 m upstream at 6-10 m/s."""
    out: list[Tick] = []
    for seed in (11, 12, 13):
        out += collect_ticks(MAP, 8, 4, seed, PlannerConfig())
    return out


def hard_overlap(tk: Tick, a: np.ndarray) -> float:
    """Deepest co-occupancy [m] of any zone on the plan's sub-grid: the literal min of
    the distances to the zone ends, beyond what the current state already had."""
    pr = tk.problem
    s = rollout(pr.s0, pr.v0, a, pr.horizon).s_sub
    if not pr.n_zone_rows:
        return 0.0
    ui, uj = s[pr.zi] - pr.z_mid2[: pr.n_zone_rows], s[pr.zj] - pr.z_mid2[pr.n_zone_rows :]
    hi_, hj = pr.z_half2[: pr.n_zone_rows], pr.z_half2[pr.n_zone_rows :]
    depth = np.minimum(hi_ - np.abs(ui), hj - np.abs(uj)) - pr.z_slack[:, None]
    return float(depth.max())


def test_plans_respect_bounds_constraints_and_zones(ticks: list[Tick]) -> None:
    assert any(t.problem.n_zone_rows for t in ticks)
    for tk in ticks:
        best, _ = solve_multistart(tk.problem, tk.starts, "projected-newton", {}, tk.start_options)
        p = tk.problem.params
        assert np.all(best.x >= p.a_min_mps2) and np.all(best.x <= p.a_max_mps2)
        assert best.max_violation <= TOL, best.message
        assert hard_overlap(tk, best.x) <= TOL


def test_slsqp_solves_the_same_problem_and_agrees(ticks: list[Tick]) -> None:
    gaps = []
    for tk in ticks[::3]:
        ours, _ = solve_multistart(tk.problem, tk.starts, "projected-newton", {}, tk.start_options)
        sl = minimize(tk.problem, tk.starts["shifted"], "slsqp")
        assert sl.method == "slsqp" and sl.max_violation <= TOL
        gaps.append((sl.objective - ours.objective) / max(1.0, abs(sl.objective)))
    assert float(np.median(gaps)) <= 1e-3


def test_bfgs_variant_runs_and_improves(ticks: list[Tick]) -> None:
    tk = ticks[-1]
    x0 = tk.starts["free_flow"]
    start = minimize(tk.problem, x0, options={"maxiter": 0})
    res = minimize(tk.problem, x0, options={"hessian": "bfgs", "maxiter": 30})
    assert res.penalised <= start.penalised
    assert res.hess_inv is not None and res.hess_inv.shape == (x0.size, x0.size)


def test_running_out_is_returned_not_raised(ticks: list[Tick]) -> None:
    tk = ticks[0]
    res = minimize(tk.problem, tk.starts["free_flow"], options={"maxiter": 1, "gtol": 0.0})
    assert not res.converged and res.nit == 1
    timed = minimize(tk.problem, tk.starts["free_flow"], options={"time_budget_s": 0.0})
    assert timed.nit >= 1 and timed.status in (0, 2, 3)


def test_malformed_input_raises(ticks: list[Tick]) -> None:
    pr = ticks[0].problem
    with pytest.raises(ValueError):
        minimize(pr, np.zeros(3))
    with pytest.raises(ValueError):
        minimize(pr, np.full(pr.n_vars, np.nan))
    with pytest.raises(ValueError):
        minimize(pr, np.zeros(pr.n_vars), method="nelder-mead")
    with pytest.raises(ValueError):
        solve_multistart(pr, {})


def test_zone_clearance_is_the_end_distance_near_the_ends() -> None:
    half = np.array([7.0])
    m, slope = zone_clearance(np.array([6.9]), half)
    assert m[0] == pytest.approx(0.1, abs=2e-3) and slope[0] == pytest.approx(-6.9 / 7.0)
    assert zone_clearance(np.array([7.0]), half)[0][0] == 0.0


@pytest.mark.parametrize("gap_m", [9.0, 15.0])
def test_a_stopped_vehicle_is_not_planned_to_reverse(gap_m: float) -> None:
    """A vehicle stopped 0.1 m inside a zone edge, another approaching that zone at
    7 m/s: at the plain penalty weight the plan backs the stopped one out (speed
    -0.06 to -0.09 m/s), which no vehicle will do, and the other drives in on it."""
    imap = default_map()
    ct = imap.conflicts
    r = int(ct.zones_for(10, 4)[0])
    s0 = np.array([ct.zone_a_in[r] - gap_m, ct.zone_b_in[r] + 0.1])
    v0 = np.array([7.0, 0.0])

    def min_speed(reverse_weight: float) -> float:
        pr = build_problem(
            imap, np.array([10, 4]), s0, v0, params=Params(reverse_weight=reverse_weight)
        )
        p = pr.params
        ff = free_flow_plan(pr.v0, pr.horizon, p.a_max_mps2, p.v_max_mps)
        best, _ = solve_multistart(pr, {"shifted": np.zeros((2, 8)), "free_flow": ff})
        return float(np.min(pr.base_v + best.x @ pr.horizon.mv_end.T))

    assert min_speed(1.0) < -0.04  # the case is one where reversing pays
    assert min_speed(Params().reverse_weight) > -0.025


# --- the dispatcher and the typed options (scipy's optimize tests: every method) ----------


def test_methods_are_named_for_what_they_are() -> None:
    assert DEFAULT_METHOD == "projected-newton"
    assert set(METHODS) == {"projected-newton", "slsqp"}
    assert PlannerConfig().method == DEFAULT_METHOD
    with pytest.raises(ValueError, match="'projected-newton' or 'slsqp'"):
        pr = build_problem(MAP, np.array([0]), np.array([10.0]), np.array([8.0]))
        minimize(pr, np.zeros((1, 8)), method="apg")


@pytest.mark.parametrize("method", sorted(METHODS))
def test_every_method_solves_a_small_problem_and_reports_itself(method: str) -> None:
    """Two vehicles crossing: every method returns a plan within the bounds, at least
    as good as its start, and calls back once per iteration with an (N, T) plan."""
    pr = build_problem(MAP, np.array([10, 4]), np.array([60.0, 60.0]), np.array([8.0, 8.0]))
    x0 = free_flow_plan(pr.v0, pr.horizon, pr.params.a_max_mps2, pr.params.v_max_mps)
    seen: list[tuple[int, ...]] = []
    res = minimize(pr, x0, method, {"maxiter": 10}, callback=lambda x: seen.append(x.shape))
    start = minimize(pr, x0, "projected-newton", {"maxiter": 0})
    assert res.method == method and res.x.shape == (2, 8) and not res.x.flags.writeable
    assert np.all(res.x >= pr.params.a_min_mps2) and np.all(res.x <= pr.params.a_max_mps2)
    assert res.penalised <= start.penalised + 1e-9
    assert seen and set(seen) == {(2, 8)}
    empty = build_problem(MAP, np.zeros(0, np.intp), np.zeros(0), np.zeros(0))
    none = minimize(empty, np.zeros((0, 8)), method)
    assert none.converged and none.x.shape == (0, 8) and none.method == method


@pytest.mark.parametrize(
    ("method", "key"), [("projected-newton", "max_iter"), ("slsqp", "gtol"), ("slsqp", "hessian")]
)
def test_an_unknown_option_is_refused_by_name(method: str, key: str) -> None:
    """scipy's _check_unknown_options, raising: a misspelt key is not a silent default."""
    pr = build_problem(MAP, np.array([10, 4]), np.array([60.0, 60.0]), np.array([8.0, 8.0]))
    x0 = np.zeros((2, 8))
    cls = METHODS[method][0]
    with pytest.raises(ValueError, match=rf"unknown option '{key}' for method '{method}'") as err:
        minimize(pr, x0, method, {key: 1})
    assert "known: " in str(err.value) and "maxiter" in str(err.value)
    with pytest.raises(ValueError, match=key):
        solve_multistart(pr, {"a": x0, "b": x0}, method, {key: 1})
    with pytest.raises(ValueError, match=key):  # per-start options too
        solve_multistart(pr, {"a": x0, "b": x0}, method, {}, {"b": {key: 1}})
    assert cls().maxiter > 0  # the defaults build


def test_options_are_typed_and_validated() -> None:
    opts = ProjectedNewtonOptions(maxiter=3.0, gtol=0, convex=0, time_budget_s=1)  # type: ignore[arg-type]
    assert (opts.maxiter, opts.gtol, opts.convex, opts.time_budget_s) == (3, 0.0, False, 1.0)
    assert type(opts.maxiter) is int and type(opts.gtol) is float
    assert ProjectedNewtonOptions().deadline is None
    with pytest.raises(ValueError, match="hessian"):
        ProjectedNewtonOptions(hessian="newton")  # type: ignore[arg-type]
    assert SlsqpOptions(maxiter=7.0).maxiter == 7  # type: ignore[arg-type]
    # a mapping and the instance it stands for give the same solve
    pr = build_problem(MAP, np.array([10, 4]), np.array([60.0, 60.0]), np.array([8.0, 8.0]))
    x0 = np.zeros((2, 8))
    a = minimize(pr, x0, options={"maxiter": 5, "hessian": "bfgs"})
    b = minimize(pr, x0, options=ProjectedNewtonOptions(maxiter=5, hessian="bfgs"))
    assert np.array_equal(a.x, b.x) and (a.nit, a.nfev) == (b.nit, b.nfev)
    with pytest.raises(TypeError):
        minimize(pr, x0, "slsqp", options=ProjectedNewtonOptions())
