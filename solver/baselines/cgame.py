"""``CgamePlanner``: the cooperative-game baseline (CGame) of the paper's section 5.3.

Source: Hang et al. 2021, cited by the APG paper as ``hang2021cooperative`` for
intersections ("cooperative games ... in which optimal strategies are derived through a
superadditive payoff function").  The seed text carries the citation key but not its
bibliography, so the exact title cannot be read off it.  The key fits P. Hang, C. Lv,
C. Huang, Y. Xing, Z. Hu, "Cooperative decision making of connected automated vehicles
at multi-lane merging zone: a coalitional game approach" (IEEE T-ITS 2021); the context
(intersections) fits better the same group's "Decision making for connected automated
vehicles at urban intersections considering social and individual benefits" (arXiv
2201.01428, a fuzzy coalitional game).  What this baseline reproduces is the APG
paper's reading of the method: every participant, HDVs included, is assumed to cooperate
to maximise the joint payoff, so "its performance deteriorates in the presence of HDVs
with various preferences".

What this version keeps: one joint payoff maximised over every vehicle's accelerations
at every tick, with the HDVs' rows of the optimum taken as what they will do — commands
they are assumed to follow, not estimates to be corrected.

What it simplifies, and why: the joint payoff is the APG's own potential (Eq. 13) with
uniform weights phi = 1 and the prior preferences alpha0/beta0 for everyone, solved by
the project's solver from the same starts as the APG (the free-flow plan and the
previous plan shifted).  The papers' Gaussian-potential-field risk, their coalition
structures and benefit allocation are not reproduced: building the comparison on the
same payoff makes CGame the APG's natural ablation — the same game with no HDV
modelling (no Shapley weights, no preference back-propagation), which is the gap the
APG paper attributes CGame's results to.

The one place where "the HDVs follow the plan" changes the problem rather than only the
closed loop: the change-of-acceleration term compares each vehicle's first step with
its *last command*, and here every vehicle seen at the previous tick — CAV, HDV or
connected HDV — is taken to have applied the row planned for it (the APG uses an HDV's
observed acceleration there).  With CAVs only, the two problems are the same at every
tick and CGame's plans equal ``APGPlanner(use_shapley=False, use_bp=False)``'s.

The plan is built as the APG builds it (phi ones, Shapley values and weights zero) from
the solver's own result, rather than through ``solver.baselines.plan_from_accel``: that
helper would rebuild the same problem to measure it and replace the solver's result
(iterations, convergence, status) with a rule-based one, losing what the RSU and the
experiments report about the solve.  The BFGS matrix is not carried across ticks (with
the default exact Hessian there is none).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from solver.apg import PlannerConfig
from solver.geometry import IntersectionMap
from solver.model import free_flow_plan, rollout, shift_plan
from solver.optimize import solve_multistart
from solver.planning import Plan, VehicleSnapshot, snapshot_ids
from solver.problem import Problem, build_problem

__all__ = ["CgamePlanner"]


@dataclass(frozen=True)
class _Memory:
    """The last tick's plan per vehicle id: the shifted start and everyone's command."""

    t_s: float
    accel: dict[str, np.ndarray]


class CgamePlanner:
    """Cooperative game: maximise the joint payoff as if every vehicle obeyed its row.

    ``config`` is the APG's (horizon, game constants, prior preferences, solver method
    and options, time budget); its Shapley settings are unused, since every phi is 1.
    """

    def __init__(self, imap: IntersectionMap, config: PlannerConfig | None = None) -> None:
        self.map = imap
        self.config = config or PlannerConfig()
        self._mem: _Memory | None = None
        self._tick = 0
        self._after_solve_s = 0.0  # decaying maximum of the work after the solve [s]
        self.last_problem: Problem | None = None  # the last tick's problem, for diagnostics

    def reset(self) -> None:
        self._mem = None
        self._tick = 0

    def plan(
        self, vehicles: Sequence[VehicleSnapshot], t_s: float, deadline_s: float | None = None
    ) -> Plan:
        t0 = time.perf_counter()
        cfg, h = self.config, self.config.horizon
        ids = snapshot_ids(vehicles)
        n = len(vehicles)
        path = np.array([v.path_index for v in vehicles], dtype=np.intp)
        s0 = np.array([v.s_m for v in vehicles], dtype=float)
        v0 = np.array([v.v_mps for v in vehicles], dtype=float)
        # the same payoff for everyone: uniform weights and the prior preferences, fixed
        alpha = np.tile(np.asarray(cfg.preferences.alpha0, dtype=float), (n, 1))
        beta = np.full(n, cfg.preferences.beta0)
        phi = np.ones(n)
        mem = self._mem
        # everyone, HDVs included, is taken to have applied its last planned row
        a_prev = np.array(
            [
                mem.accel[v.vehicle_id][0]
                if mem is not None and v.vehicle_id in mem.accel
                else (v.a_mps2 if np.isfinite(v.a_mps2) else 0.0)
                for v in vehicles
            ],
            dtype=float,
        )
        problem = build_problem(
            self.map,
            path,
            s0,
            v0,
            a_prev,
            phi=phi,
            alpha=alpha,
            beta=beta,
            horizon=h,
            params=cfg.params,
            prune=cfg.prune,
        )
        self.last_problem = problem
        free = free_flow_plan(v0, h, cfg.params.a_max_mps2, cfg.params.v_max_mps)
        starts = {"free_flow": free}
        if mem is not None and any(vid in mem.accel for vid in ids):
            shifted = free.copy()
            for k, vid in enumerate(ids):
                if vid in mem.accel:
                    shifted[k] = mem.accel[vid]
            starts = {"shifted": shift_plan(shifted, t_s - mem.t_s, h), **starts}
        result, _ = solve_multistart(problem, starts, cfg.method, self._options(deadline_s))
        t_solved = time.perf_counter()
        a = np.asarray(result.x)
        ro = rollout(s0, v0, a, h)
        self._mem = _Memory(t_s=t_s, accel={vid: a[k].copy() for k, vid in enumerate(ids)})
        self._tick += 1
        self._after_solve_s = max(time.perf_counter() - t_solved, 0.95 * self._after_solve_s)
        return Plan(
            tick=self._tick,
            t_s=t_s,
            vehicle_ids=ids,
            kinds=tuple(v.kind for v in vehicles),
            accel=a,
            s_m=ro.s_end,
            v_mps=ro.v_end,
            phi=phi,
            shapley=np.zeros(n),
            weight=np.zeros(n),
            alpha=alpha,
            beta=beta,
            result=result,
            n_zone_pairs=problem.n_zone_rows,
            n_follow_pairs=problem.n_follow_rows,
            elapsed_s=time.perf_counter() - t0,
            dt_s=h.dt_s,
        )

    def _options(self, deadline_s: float | None) -> dict[str, Any]:
        """The solver's options with the tick's deadline, as the APG passes it: what is
        left before ``deadline_s`` (``time.monotonic()``) less what the work after the
        solve took lately becomes the solver's hard stop and its budget."""
        options = dict(self.config.options)
        budget = self.config.time_budget_s
        if deadline_s is not None:
            left = deadline_s - time.monotonic() - self._after_solve_s
            options["deadline"] = time.perf_counter() + left
            budget = left if budget is None else min(budget, left)
        if budget is not None:
            options["time_budget_s"] = max(budget, 0.0)
        return options
