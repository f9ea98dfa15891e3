"""``method="slsqp"``: scipy's SLSQP maximising S under the same constraints as hard
inequalities (``utility.constraint_jacobian``), the same bounds and the same gradients:
the baseline and oracle the paper's solver is measured against (``apg bench solver``)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import optimize as sopt

from solver.optimize._options import coerce
from solver.optimize._result import OptimizeResult, result_at
from solver.problem import Problem
from solver.utility import constraint_jacobian, objective

__all__ = ["METHOD", "SlsqpOptions", "slsqp"]

METHOD = "slsqp"


@dataclass(frozen=True)
class SlsqpOptions:
    """The options of ``method="slsqp"``: scipy's ``maxiter`` and ``ftol``.

    ``time_budget_s`` and ``deadline`` are accepted so that a planner can hand its tick's
    budget to whichever method it runs, and ignored: scipy's SLSQP cannot stop on the
    clock, it runs to ``maxiter``.
    """

    maxiter: int = 100
    ftol: float = 1e-8
    time_budget_s: float | None = None
    deadline: float | None = None

    def __post_init__(self) -> None:
        coerce(
            self, ints=("maxiter",), floats=("ftol",), optional_floats=("time_budget_s", "deadline")
        )


def slsqp(
    problem: Problem,
    x0: np.ndarray,
    opts: SlsqpOptions,
    callback: Callable[[np.ndarray], None] | None,
) -> OptimizeResult:
    """Maximise S from ``x0`` under the hard constraints; the caller has checked ``x0``
    and that there are variables."""
    t0 = time.perf_counter()
    lo, hi = problem.lower.ravel(), problem.upper.ravel()
    x0 = np.clip(np.asarray(x0, dtype=float).ravel(), lo, hi)
    nfev = 0

    def fun(v: np.ndarray) -> tuple[float, np.ndarray]:
        nonlocal nfev
        nfev += 1
        return objective(problem, v, constraints=False)

    cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def cons(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = v.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = constraint_jacobian(problem, v)
        return cache[key]

    res = sopt.minimize(
        fun,
        x0,
        jac=True,
        method="SLSQP",
        bounds=sopt.Bounds(lo, hi),
        constraints=[{"type": "ineq", "fun": lambda v: cons(v)[0], "jac": lambda v: cons(v)[1]}],
        callback=None
        if callback is None
        else (lambda v: callback(v.reshape(problem.n_vehicles, problem.horizon.steps))),
        options={"maxiter": opts.maxiter, "ftol": opts.ftol},
    )
    status = 0 if res.success else (1 if res.status == 9 else 4)
    return result_at(
        problem, np.clip(res.x, lo, hi), int(res.nit), nfev, status, str(res.message), t0, METHOD
    )
