"""``method="projected-newton"``: the paper's solver (Eqs. 15-18), bounded and projected.

The constraints enter as squared residuals with weight ``Params.penalty`` (Eq. 15).
Each iteration holds the variables at a bound that the gradient pushes against (the
working set, as in L-BFGS-B), takes a Newton step on the others, and backtracks along
the projected path (Armijo, Eq. 16, written for minimisation); it stops by the
projected gradient's infinity norm (Eq. 18), by stalling, by an iteration cap or by a
wall-clock budget.  ``converged=False`` is the normal case: the problem is badly
conditioned and its optimum sits on a vertex, so the best iterate is returned.

The step's curvature (``hessian=``):

* ``"exact"`` (the default): the problem's structured Hessian (``solver.curvature``),
  its TTCP part clipped to PSD, factorised by a modified Cholesky per group of coupled
  vehicles with a Levenberg-Marquardt shift carried from step to step;
* ``"bfgs"``: the paper's BFGS inverse Hessian (Eq. 17), seeded with the inverse of the
  Hessian's per-vehicle blocks, or with a matrix carried from the last tick.

Why the exact Hessian is the default, and what each safeguard fixed: docs/solver.md,
"The solver's curvature".
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs

from solver.curvature import hessian
from solver.optimize._compiled import AVAILABLE as compiled_loop
from solver.optimize._compiled import newton_exact
from solver.optimize._options import coerce
from solver.optimize._result import STATUS, OptimizeResult, result_at
from solver.problem import Problem
from solver.utility import objective

__all__ = ["METHOD", "ProjectedNewtonOptions", "projected_newton"]

METHOD = "projected-newton"


_INTS = (
    "maxiter",
    "race_iter",
    "stall_window",
    "max_backtracks",
    "lm_retries",
    "hessian_every",
    "polish_iter",
)
_FLOATS = (
    "gtol",
    "ftol",
    "c1",
    "max_step_mps2",
    "damp0",
    "lm_relax",
    "polish_tol",
    "polish_penalty",
    "damping",
)


@dataclass(frozen=True)
class ProjectedNewtonOptions:
    """The options of ``method="projected-newton"``; units in the comments."""

    maxiter: int = 25  # iteration cap per start (in a race: for the leading start in all)
    race_iter: int = 4  # solve_multistart: iterations every start gets before the best goes on
    gtol: float = 1e-3  # Eq. 18: projected-gradient infinity norm
    ftol: float = 3e-5  # relative decrease over `stall_window` iterations below which it stalled
    stall_window: int = 2
    time_budget_s: float | None = None  # wall clock per start; None = iterations alone
    # a hard stop (time.perf_counter() seconds) for every phase of the solve: an iteration
    # is not begun unless one like the last would end before it
    deadline: float | None = None
    c1: float = 1e-4  # Armijo constant
    max_backtracks: int = 12
    hessian: Literal["exact", "bfgs"] = "exact"  # structured Newton | the paper's Eq. 17
    max_step_mps2: float = 6.0  # largest change of any acceleration in one iteration
    convex: bool = True  # clip each pair's TTCP curvature to PSD (curvature.hessian)
    damp0: float = 0.0  # starting shift of the Newton model (a solve continued passes its own)
    lm_retries: int = 2  # re-solves with a stiffer model before the gradient fallback
    hold_outward: bool = True  # hold bound variables the Newton step pushes outward
    lm_relax: float = 0.3  # the Newton model's shift shrinks by this after a whole step
    hessian_every: int = 1  # exact Hessian every k iterations, chord steps between
    polish_iter: int = 6  # extra iterations for a plan still violating a constraint (race only)
    polish_tol: float = 0.05  # [m or m/s] what "violating" means there
    polish_penalty: float = 10.0  # the polish runs with the penalty weight times this
    damping: float = 1e-3  # smallest eigenvalue of the BFGS seed blocks
    # the exact-Hessian loop compiled whole (``_compiled``, on Linux); False: this
    # module's Python loop, the compiled one's reference (a callback always runs here)
    compiled: bool = True
    # a BFGS matrix (N*T, N*T) to start from (the planner carries it across ticks)
    hess_inv0: Any = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        coerce(
            self,
            ints=_INTS,
            floats=_FLOATS,
            optional_floats=("time_budget_s", "deadline"),
            bools=("convex", "hold_outward", "compiled"),
        )
        if self.hessian not in ("exact", "bfgs"):
            raise ValueError("option hessian must be 'exact' or 'bfgs'")


def _modified_cholesky(hf: np.ndarray, shift0: float) -> tuple[np.ndarray, float]:
    """Cholesky factor (LAPACK ``potrf``, lower) of ``hf + shift I`` with the smallest
    shift, in x4 steps from ``shift0``, that makes it positive definite."""
    scale = max(float(np.mean(np.abs(np.diag(hf)))), 1e-8)
    shift = shift0
    n = hf.shape[0]
    for _ in range(60):
        work = np.array(hf, order="F")  # LAPACK works in place on Fortran order
        work.flat[:: n + 1] += shift
        factor, info = dpotrf(work, lower=1, clean=0, overwrite_a=1)
        if info == 0:
            return factor, shift
        shift = max(4.0 * shift, 1e-6 * scale)
    raise np.linalg.LinAlgError("could not make the Hessian positive definite")


@dataclass(frozen=True)
class _Factor:
    """A factorised, shifted Hessian on the free variables, group by group."""

    free: np.ndarray
    singles: np.ndarray
    single_blocks: np.ndarray  # (k, T, T), held variables as identity rows
    single_free: np.ndarray  # (k, T)
    single_raw: np.ndarray  # (k, T, T) their Hessian blocks, unmasked
    groups: tuple[tuple[np.ndarray, np.ndarray], ...]  # (variable indices, Cholesky factor)
    shift: float

    def solve(self, g: np.ndarray, nv: int, nt: int, hold: np.ndarray | None = None) -> np.ndarray:
        """The Newton step ``-(H + shift I)^-1 g`` on the free variables; with ``hold``,
        also with those (free) variables fixed at zero, without a new factorisation: the
        bordered system ``x = y + W lam``, ``W = A^-1 E_hold``, ``lam`` such that
        ``x_hold = 0`` (one extra triangular solve with a column per held variable)."""
        d = np.zeros(g.shape[0])
        if self.singles.size:
            fr, blocks = self.single_free, self.single_blocks
            if hold is not None:
                held = hold.reshape(nv, nt)[self.singles]
                if held.any():
                    fr = fr & ~held
                    keep = fr[:, :, None] & fr[:, None, :]
                    blocks = np.where(keep, self.single_raw, np.eye(nt))
            rhs = np.where(fr, -g.reshape(nv, nt)[self.singles], 0.0)
            sol = np.linalg.solve(blocks, rhs[..., None])[..., 0]
            d.reshape(nv, nt)[self.singles] = sol
        for idx, factor in self.groups:
            y = dpotrs(factor, -g[idx], lower=1)[0]
            pos = np.flatnonzero(hold[idx]) if hold is not None else ()
            if len(pos):
                e = np.zeros((idx.size, len(pos)))
                e[pos, np.arange(len(pos))] = 1.0
                w = dpotrs(factor, e, lower=1)[0]
                y = y - w @ np.linalg.solve(w[pos], y[pos])
                y[pos] = 0.0
            d[idx] = y
        return d


def _factorize(problem: Problem, hfull: np.ndarray, free: np.ndarray, shift0: float) -> _Factor:
    """Factorise ``H + shift I`` on the free variables, group by group.

    Vehicles coupled by no pair row have a positive definite Hessian block of their own
    (self terms and speed residuals only): one batched solve does them all, a held
    variable set to an identity row.  Each coupled group gets its own modified Cholesky
    factorisation, so the cost follows the interacting clusters, not the vehicle count.
    """
    nt = problem.horizon.steps
    nv = problem.n_vehicles
    singles = problem.singles
    raw = blocks = np.zeros((0, nt, nt))
    fr = np.zeros((0, nt), dtype=bool)
    if singles.size:
        h4 = hfull.reshape(nv, nt, nv, nt)
        fr = free.reshape(nv, nt)[singles]
        keep = fr[:, :, None] & fr[:, None, :]
        raw = h4[singles, :, singles, :]
        blocks = np.where(keep, raw, np.eye(nt))
    groups = []
    shift = 0.0
    for grp in problem.groups:
        idx = (grp[:, None] * nt + np.arange(nt)).ravel()
        idx = idx[free[idx]]
        if idx.size:
            factor, sh = _modified_cholesky(hfull[np.ix_(idx, idx)], shift0)
            groups.append((idx, factor))
            shift = max(shift, sh)
    return _Factor(free, singles, blocks, fr, raw, tuple(groups), shift)


def _block_seed(problem: Problem, x: np.ndarray, damping: float) -> np.ndarray:
    """Inverse of the Hessian's per-vehicle diagonal blocks, eigenvalues clipped positive:
    the structured start of the BFGS matrix."""
    nv, nt = problem.n_vehicles, problem.horizon.steps
    hb = hessian(problem, x).reshape(nv, nt, nv, nt)
    diag = np.arange(nv)
    blocks = hb[diag, :, diag, :]  # (N, T, T)
    w, q = np.linalg.eigh(blocks)
    w = np.maximum(w, damping)
    inv = np.einsum("nab,nb,ncb->nac", q, 1.0 / w, q)
    full = np.zeros((nv, nt, nv, nt))
    full[diag, :, diag, :] = inv
    return full.reshape(nv * nt, nv * nt)


# what a successful line search returns: the new point, its value and gradient, and the
# number of halvings it took
_Found = tuple[np.ndarray, float, np.ndarray, int]


def _line_search(
    problem: Problem,
    x: np.ndarray,
    f: float,
    g: np.ndarray,
    d: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    opts: ProjectedNewtonOptions,
    cuts: int | None = None,
) -> tuple[_Found | None, int]:
    """Armijo backtracking along the projected path (Eq. 16, written for minimisation),
    the step first shortened to ``max_step_mps2`` in its largest component, halved at
    most ``cuts`` times (default ``max_backtracks``).  Returns the new point, its value,
    gradient and the number of halvings (None if none was good enough), and the number
    of evaluations spent."""
    big = float(np.max(np.abs(d), initial=0.0))
    if big == 0.0:
        return None, 0
    step = min(1.0, opts.max_step_mps2 / big)
    limit = opts.max_backtracks if cuts is None else cuts + 1
    for k in range(limit):
        xn = np.clip(x + step * d, lo, hi)
        decrease = float(g @ (xn - x))
        if decrease >= 0.0:
            return None, k
        fn, gn = objective(problem, xn)
        if fn <= f + opts.c1 * decrease:
            return (xn, fn, gn, k), k + 1
        step *= 0.5
    return None, limit


class _NewtonModel:
    """The exact-Hessian step: a factorisation of the shifted Hessian on the free
    variables, refreshed every ``hessian_every`` iterations, and its Levenberg-Marquardt
    shift, relaxed after a whole step and stiffened after a cut one."""

    hess_inv = None  # no BFGS matrix to hand on

    def __init__(self, problem: Problem, opts: ProjectedNewtonOptions) -> None:
        self.problem, self.opts = problem, opts
        self.scale = np.ones(problem.n_vars)  # the Hessian's diagonal: the fallback's scaling
        self.shift = self.damp = opts.damp0
        self.factor: _Factor | None = None
        self.hfull: np.ndarray | None = None
        self.age, self.last_full = 0, True
        self.newton = False  # whether the last step was the Newton step's own

    def _refresh(self, x: np.ndarray, free: np.ndarray) -> None:
        """A fresh Hessian every ``hessian_every`` iterations; in between the last
        factorisation is reused (a chord step) while the free set stays the same and
        the last step was taken whole."""
        f = self.factor
        stale = (
            f is None
            or self.age >= self.opts.hessian_every
            or not np.array_equal(free, f.free)
            or not self.last_full
        )
        if stale:
            self.hfull = hessian(self.problem, x, convex=self.opts.convex)
            self.factor = _factorize(self.problem, self.hfull, free, self.damp)
            self.scale = np.maximum(np.diag(self.hfull), 1e-8)
            self.age = 0

    def _direction(
        self, factor: _Factor, x: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> np.ndarray:
        """The Newton step; a variable at a bound released because its gradient points
        inward may still be pushed outward by it (the coupling): hold it, or the
        projection bends the step and the line search cuts it."""
        nv, nt = self.problem.n_vehicles, self.problem.horizon.steps
        d = factor.solve(g, nv, nt)
        out = factor.free & (((x <= lo) & (d < 0)) | ((x >= hi) & (d > 0)))
        if self.opts.hold_outward and out.any():
            d = factor.solve(g, nv, nt, hold=out)
        return d

    def step(
        self,
        x: np.ndarray,
        f: float,
        g: np.ndarray,
        free: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> tuple[_Found | None, int]:
        """Newton step and line search; when even a quarter of the step fails the model
        is off (Levenberg-Marquardt): stiffen it and solve again, up to ``lm_retries``
        times, rather than creep along a bad direction."""
        self._refresh(x, free)
        factor, hfull = self.factor, self.hfull
        assert factor is not None and hfull is not None
        found: _Found | None = None
        self.newton = False
        nfev = 0
        retries = self.opts.lm_retries
        for attempt in range(retries + 1):
            d = self._direction(factor, x, g, lo, hi)
            found, spent = _line_search(self.problem, x, f, g, d, lo, hi, self.opts, cuts=2)
            nfev += spent
            if found is not None or attempt == retries:
                self.newton = found is not None
                break
            stiffer = max(4.0 * factor.shift, 1e-2 * float(np.mean(self.scale)))
            factor = self.factor = _factorize(self.problem, hfull, free, stiffer)
        self.shift = factor.shift
        self.age += 1
        return found, nfev

    def accept(
        self, x: np.ndarray, g: np.ndarray, xn: np.ndarray, gn: np.ndarray, cuts: int
    ) -> None:
        """Levenberg-Marquardt damping after a step taken: relaxed after a whole Newton
        step, stiffened when it had to be cut back (the model overreached).  Only the
        Newton step's own cuts count: the gradient fallback's say nothing of the model
        (docs/solver.md, "The solver's curvature")."""
        if self.age == 1:
            if not self.newton:
                self.damp = 4.0 * max(self.shift, 1e-3)
            elif cuts == 0:
                self.damp = self.opts.lm_relax * self.shift
            else:
                self.damp = max(self.shift, 1e-3) * 2.0**cuts
        self.last_full = cuts == 0


class _BfgsModel:
    """The paper's quasi-Newton step: a BFGS inverse Hessian (Eq. 17) restricted to the
    free variables, restarted from the structured seed when it stops giving descent."""

    def __init__(self, problem: Problem, x: np.ndarray, opts: ProjectedNewtonOptions) -> None:
        self.problem, self.opts = problem, opts
        self.scale = np.ones(x.size)
        self.damp = opts.damp0  # no Newton model to damp: handed on unchanged
        n, warm = x.size, opts.hess_inv0
        self.hess_inv = (
            np.array(warm, dtype=float)
            if warm is not None and np.shape(warm) == (n, n)
            else _block_seed(problem, x, opts.damping)
        )

    def step(
        self,
        x: np.ndarray,
        f: float,
        g: np.ndarray,
        free: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> tuple[_Found | None, int]:
        """Quasi-Newton step on the free variables and a full line search."""
        hinv = self.hess_inv
        d = np.where(free, -(hinv @ np.where(free, g, 0.0)), 0.0)
        if d @ g >= 0:  # not a descent direction: restart from the structured seed
            hinv = self.hess_inv = _block_seed(self.problem, x, self.opts.damping)
            d = np.where(free, -(hinv @ np.where(free, g, 0.0)), 0.0)
        return _line_search(self.problem, x, f, g, d, lo, hi, self.opts)

    def accept(
        self, x: np.ndarray, g: np.ndarray, xn: np.ndarray, gn: np.ndarray, cuts: int
    ) -> None:
        """BFGS update of the inverse Hessian (Eq. 17), skipped when the curvature
        condition ``s.y > 0`` fails (relative to ``|s| |y|``)."""
        hinv = self.hess_inv
        s, y = xn - x, gn - g
        sy = float(s @ y)
        if sy > 1e-10 * np.linalg.norm(s) * np.linalg.norm(y):
            hy = hinv @ y
            rho = 1.0 / sy
            hinv += (rho * rho * (sy + float(y @ hy))) * np.outer(s, s) - rho * (
                np.outer(hy, s) + np.outer(s, hy)
            )


def _out_of_time(deadline: float | None, nit: int, t_iter: float, t_last: float) -> bool:
    """Whether the hard ``deadline`` has passed, or an iteration as long as the last
    would end past it (from the second on: the first has no last to go by)."""
    if deadline is None:
        return False
    return t_iter >= deadline or (nit > 1 and t_iter + (t_iter - t_last) >= deadline)


def _working_set(x: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The free variables: all but those at a bound the gradient pushes against."""
    return ~(((x <= lo) & (g > 0)) | ((x >= hi) & (g < 0)))


def _stalled(history: list[float], opts: ProjectedNewtonOptions) -> bool:
    """Relative decrease over the last ``stall_window`` iterations below ``ftol``."""
    fn, window = history[-1], opts.stall_window
    return len(history) > window and history[-window - 1] - fn <= opts.ftol * max(1.0, abs(fn))


def projected_newton(
    problem: Problem,
    x0: np.ndarray,
    opts: ProjectedNewtonOptions,
    callback: Callable[[np.ndarray], None] | None,
) -> OptimizeResult:
    """Minimise the penalised objective from ``x0`` within the box bounds (see the
    module docstring); the caller has checked ``x0`` and that there are variables."""
    t0 = time.perf_counter()
    lo, hi = problem.lower.ravel(), problem.upper.ravel()
    budget = opts.time_budget_s
    deadline = None if budget is None else t0 + budget
    x = np.clip(np.asarray(x0, dtype=float).ravel(), lo, hi)
    if opts.hessian == "exact" and opts.compiled and callback is None and compiled_loop:
        x, nit, nfev, status, damp = newton_exact(problem, x, opts, t0)
        res = result_at(problem, x, nit, nfev, status, STATUS[status], t0, METHOD)
        return replace(res, damping=damp)
    f, g = objective(problem, x)
    nfev = 1
    model: _NewtonModel | _BfgsModel = (
        _NewtonModel(problem, opts) if opts.hessian == "exact" else _BfgsModel(problem, x, opts)
    )
    history = [f]
    status, nit = 1, 0
    t_iter = t0
    for nit in range(1, opts.maxiter + 1):
        t_last, t_iter = t_iter, time.perf_counter()
        if _out_of_time(opts.deadline, nit, t_iter, t_last):
            nit -= 1  # this one was not run
            status = 2
            break
        pg = x - np.clip(x - g, lo, hi)
        if np.max(np.abs(pg), initial=0.0) <= opts.gtol:  # Eq. 18
            status = 0
            break
        free = _working_set(x, g, lo, hi)
        found, spent = model.step(x, f, g, free, lo, hi)
        nfev += spent
        if found is None:
            # the projection bent the quasi-Newton step into an ascent (a free variable
            # pushed against its bound): fall back to the diagonally scaled gradient
            sd = np.where(free, -g / model.scale, 0.0)
            found, spent = _line_search(problem, x, f, g, sd, lo, hi, opts)
            nfev += spent
        if found is None:
            status = 4
            break
        xn, fn, gn, cuts = found
        model.accept(x, g, xn, gn, cuts)
        history.append(fn)
        stalled = _stalled(history, opts)
        x, f, g = xn, fn, gn
        if callback is not None:
            callback(x.reshape(problem.n_vehicles, problem.horizon.steps))
        if stalled:
            status = 3
            break
        if deadline is not None and time.perf_counter() >= deadline:
            status = 2
            break
    res = result_at(problem, x, nit, nfev, status, STATUS[status], t0, METHOD)
    return replace(res, hess_inv=model.hess_inv, damping=model.damp)
