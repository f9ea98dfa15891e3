"""The outcome of one solve: a frozen :class:`OptimizeResult`, as every method returns it."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from solver.problem import Problem
from solver.utility import evaluate

__all__ = ["STATUS", "OptimizeResult", "result_at"]

STATUS = {
    0: "converged: projected gradient below gtol (Eq. 18)",
    1: "iteration cap reached",
    2: "wall-clock budget reached",
    3: "stalled: no further decrease",
    4: "line search failed",
}


@dataclass(frozen=True)
class OptimizeResult:
    """Outcome of one solve.  ``objective`` is the potential S at ``x`` (maximised);
    ``penalised`` the minimised ``-S + penalty``; ``max_violation`` [m or m/s]."""

    x: np.ndarray
    objective: float
    penalised: float
    max_violation: float
    nit: int
    nfev: int
    converged: bool
    status: int
    message: str
    elapsed_s: float
    method: str
    start: str = ""
    terms: dict[str, float] = field(default_factory=dict)
    # the final BFGS matrix (projected-newton with hessian="bfgs"), to warm the next solve
    hess_inv: np.ndarray | None = field(default=None, repr=False)
    damping: float = 0.0  # final Levenberg-Marquardt shift of the Newton model


def result_at(
    problem: Problem,
    x: np.ndarray,
    nit: int,
    nfev: int,
    status: int,
    message: str,
    t0: float,
    method: str,
) -> OptimizeResult:
    """The result of a solve that ended at ``x`` (flat or (N, T)), measured on
    ``problem``: potential, penalised objective, named terms, worst violation;
    ``elapsed_s`` counts from ``t0`` (``time.perf_counter()``)."""
    ev = evaluate(problem, x, grad=False)
    x = x.reshape(problem.n_vehicles, problem.horizon.steps).copy()
    x.setflags(write=False)
    return OptimizeResult(
        x=x,
        objective=ev.potential,
        penalised=ev.objective,
        max_violation=ev.max_violation,
        nit=nit,
        nfev=nfev,
        converged=status == 0,
        status=status,
        message=message,
        elapsed_s=time.perf_counter() - t0,
        method=method,
        terms=ev.terms,
    )
