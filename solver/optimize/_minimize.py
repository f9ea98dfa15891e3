"""The entry points, shaped like ``scipy.optimize.minimize``: :func:`minimize` runs one
method from one start, :func:`solve_multistart` one method from several starts (the
tick uses the shifted previous plan and the free-flow plan) and keeps the best by the
penalised objective.

A method is a module of this package with its typed options and its solve function;
``METHODS`` names them.  ``options`` is a mapping (or the method's options instance);
a key the method does not know raises ``ValueError``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any, Protocol

import numpy as np

from solver.optimize import _projected_newton, _slsqp
from solver.optimize._options import check_unknown_options, options_from
from solver.optimize._projected_newton import ProjectedNewtonOptions
from solver.optimize._result import STATUS, OptimizeResult, result_at
from solver.optimize._slsqp import SlsqpOptions
from solver.problem import Problem

__all__ = ["DEFAULT_METHOD", "METHODS", "minimize", "solve_multistart"]

Options = Mapping[str, Any] | ProjectedNewtonOptions | SlsqpOptions
Callback = Callable[[np.ndarray], None]


class _Solve(Protocol):
    def __call__(
        self, problem: Problem, x0: np.ndarray, opts: Any, callback: Callback | None
    ) -> OptimizeResult: ...


# method name -> (its options class, its solve function)
METHODS: dict[str, tuple[type, _Solve]] = {
    _projected_newton.METHOD: (ProjectedNewtonOptions, _projected_newton.projected_newton),
    _slsqp.METHOD: (SlsqpOptions, _slsqp.slsqp),
}
DEFAULT_METHOD = _projected_newton.METHOD


def _method(method: str) -> tuple[type, _Solve]:
    try:
        return METHODS[method]
    except KeyError:
        known = " or ".join(repr(m) for m in METHODS)
        raise ValueError(f"unknown method {method!r}: use {known}") from None


def minimize(
    problem: Problem,
    x0: np.ndarray,
    method: str = DEFAULT_METHOD,
    options: Options | None = None,
    callback: Callback | None = None,
) -> OptimizeResult:
    """Maximise the potential of ``problem`` from ``x0`` (N, T) accelerations [m/s^2].

    Running out of iterations or time is returned in ``status``, never raised; only a
    malformed start, an unknown method or an unknown option raises ``ValueError``.
    """
    x0 = np.asarray(x0, dtype=float)
    if x0.size != problem.n_vars or not np.all(np.isfinite(x0)):
        raise ValueError(f"x0 must hold {problem.n_vars} finite accelerations")
    cls, solve = _method(method)
    opts: Any = options_from(method, cls, options)
    if problem.n_vars == 0:
        t0 = time.perf_counter()
        return result_at(
            problem, x0.reshape(0, problem.horizon.steps), 0, 0, 0, STATUS[0], t0, method
        )
    return solve(problem, x0, opts, callback)


def _continue(
    problem: Problem,
    prev: OptimizeResult,
    method: str,
    opts: ProjectedNewtonOptions,
    maxiter: int,
    budget: float | None,
    t0: float,
) -> OptimizeResult | None:
    """Go on from ``prev`` for ``maxiter`` more iterations with its damping and BFGS
    matrix, inside what is left of ``budget``; the result counts ``prev``'s work too."""
    if maxiter <= 0:
        return None
    if opts.deadline is not None and time.perf_counter() >= opts.deadline:
        return None
    more_opts = replace(opts, maxiter=maxiter, hess_inv0=prev.hess_inv, damp0=prev.damping)
    if budget is not None:
        more_opts = replace(more_opts, time_budget_s=max(budget - (time.perf_counter() - t0), 0.0))
    more = minimize(problem, prev.x, method, more_opts)
    return replace(more, nit=prev.nit + more.nit, nfev=prev.nfev + more.nfev)


def _race(
    problem: Problem,
    starts: Mapping[str, np.ndarray],
    method: str,
    full: ProjectedNewtonOptions,
    start_options: Mapping[str, Mapping[str, Any]],
    t0: float,
) -> dict[str, OptimizeResult]:
    """Every start for ``race_iter`` iterations; the leader goes on to ``maxiter``, then
    gets a polish at a stiffer penalty if it still violates a constraint."""
    race = min(full.race_iter, full.maxiter)
    budget = full.time_budget_s
    heat = replace(full, maxiter=race)
    if budget is not None:
        heat = replace(heat, time_budget_s=budget / (2 * len(starts)))
    runs = {
        name: minimize(problem, x0, method, _with(method, heat, start_options.get(name, {})))
        for name, x0 in starts.items()
    }
    lead = min(runs, key=lambda k: runs[k].penalised)
    first = runs[lead]
    # the leader goes on to the cap; a plan still violating a constraint gets
    # `polish_iter` more (safety first)
    if first.status not in (0, 3):  # converged or stalled: nothing to gain
        more = _continue(problem, first, method, full, full.maxiter - race, budget, t0)
        if more is not None and more.penalised <= first.penalised:
            runs[lead] = more
    cur = runs[lead]
    if cur.max_violation > full.polish_tol and cur.status != 2:
        # a residual left at the end is where the reward's pull balances the
        # penalty's (r ~ gradient / (2 penalty)); more iterations at the same weight
        # cannot remove it, a stiffer penalty does
        prm = problem.params
        stiff = replace(problem, params=replace(prm, penalty=prm.penalty * full.polish_penalty))
        more = _continue(stiff, cur, method, full, full.polish_iter, budget, t0)
        if more is not None:
            more = replace(
                result_at(
                    problem, more.x, more.nit, more.nfev, more.status, more.message, t0, method
                ),
                hess_inv=more.hess_inv,
                damping=more.damping,
            )
            if more.max_violation < cur.max_violation or more.penalised <= cur.penalised:
                runs[lead] = more
    return runs


def _with(method: str, opts: Any, overrides: Mapping[str, Any]) -> Any:
    """``opts`` with the keys of ``overrides`` replaced, unknown keys refused."""
    if not overrides:
        return opts
    check_unknown_options(method, type(opts), overrides)
    return replace(opts, **overrides)


def solve_multistart(
    problem: Problem,
    starts: Mapping[str, np.ndarray],
    method: str = DEFAULT_METHOD,
    options: Options | None = None,
    start_options: Mapping[str, Mapping[str, Any]] | None = None,
) -> tuple[OptimizeResult, dict[str, OptimizeResult]]:
    """Solve from every named start and keep the best by penalised objective.

    With ``method="projected-newton"`` the starts race: each runs ``race_iter``
    iterations, then only the best continues up to ``maxiter`` iterations in all, so a
    second start costs a few iterations rather than a whole solve.  A plan still
    violating a constraint by more than ``polish_tol`` then gets ``polish_iter`` more
    iterations with the penalty weight times ``polish_penalty`` (a penalty leaves a
    residual of about gradient / (2 weight) however long it runs).  A time budget in
    the options bounds the whole call.  ``start_options`` override the options for the
    start they name.  Returns the best result and each start's own.
    """
    if not starts:
        raise ValueError("at least one start is needed")
    start_options = start_options or {}
    t0 = time.perf_counter()
    if method == _projected_newton.METHOD and len(starts) > 1:
        full = options_from(method, ProjectedNewtonOptions, options)
        runs = _race(problem, starts, method, full, start_options, t0)
    else:
        cls, _ = _method(method)
        base: Any = options_from(method, cls, options)
        runs = {
            name: minimize(problem, x0, method, _with(method, base, start_options.get(name, {})))
            for name, x0 in starts.items()
        }
    best_name = min(runs, key=lambda k: runs[k].penalised)
    best = runs[best_name]
    merged = replace(
        best,
        nit=sum(r.nit for r in runs.values()),
        nfev=sum(r.nfev for r in runs.values()),
        elapsed_s=time.perf_counter() - t0,
        start=best_name,
    )
    return merged, runs
