"""The exact-Hessian projected Newton iteration compiled whole (numba).

:func:`solver.optimize._projected_newton.projected_newton` with ``hessian="exact"`` is
the reference: the same iteration in Python and numpy, each step a few numpy or LAPACK
calls on arrays of a few hundred numbers.  There the calls' overhead, not their
arithmetic, is the solve's cost (docs/performance.md, "The solve against its
arithmetic"); here the whole loop -- working set, Newton step by groups of coupled
vehicles, the held-variable bordered solve, the Levenberg-Marquardt shift, Armijo
backtracking along the projected path, the gradient fallback, the stall and deadline
tests -- is one compiled call that reaches the objective and Hessian kernels of
``solver.kernels`` directly.

It follows the reference decision for decision; only the rounding differs (its own
Cholesky and LU on the small blocks, sums in loop order), so its iterates match the
reference's to rounding until an ill-conditioned step amplifies the difference
(``tests/solver/test_compiled_newton.py`` holds the two to each other).

The deadline reads the same clock as ``time.perf_counter()`` (``CLOCK_MONOTONIC``)
through ``clock_gettime``, which numba calls by name, so the compiled loop honours a
tick's hard deadline exactly as the Python loop does.
"""

from __future__ import annotations

import math
import sys
from typing import Any

import numpy as np
from numba import njit, types

from solver.kernels import _hessian_kernel, _objective_kernel, _shared
from solver.problem import Problem

__all__ = ["AVAILABLE", "evaluate_repeatedly", "newton_exact", "objective_args"]

_jit = njit(cache=True, nogil=True)

_CLOCK_MONOTONIC = 1  # Linux: what time.perf_counter() reads
# elsewhere the clock's number differs (and perf_counter may read another clock): the
# Python loop runs there (``projected_newton`` asks ``AVAILABLE``)
AVAILABLE = sys.platform.startswith("linux")
_clock_gettime = types.ExternalFunction("clock_gettime", types.intc(types.intc, types.voidptr))


@_jit
def _now(buf: np.ndarray) -> float:
    """``time.perf_counter()``: ``CLOCK_MONOTONIC`` in seconds."""
    _clock_gettime(_CLOCK_MONOTONIC, buf.ctypes)  # type: ignore[call-overload]
    return buf[0] + buf[1] * 1e-9


@_jit
def _cho_solve(lf: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(L L^T)^-1 b`` for the lower factor ``lf`` (what LAPACK's potrs does)."""
    n = b.shape[0]
    y = b.copy()
    for i in range(n):
        acc = y[i]
        for k in range(i):
            acc -= lf[i, k] * y[k]
        y[i] = acc / lf[i, i]
    for i in range(n - 1, -1, -1):
        acc = y[i]
        for k in range(i + 1, n):
            acc -= lf[k, i] * y[k]
        y[i] = acc / lf[i, i]
    return y


@_jit
def _lu_solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a^-1 b`` by Gaussian elimination with partial pivoting (``np.linalg.solve``);
    ``a`` and ``b`` are overwritten.  A zero pivot gives inf/NaN, as a singular block
    would through LAPACK, for the line search to refuse."""
    n = b.shape[0]
    for c in range(n):
        p = c
        big = abs(a[c, c])
        for r in range(c + 1, n):
            if abs(a[r, c]) > big:
                big, p = abs(a[r, c]), r
        if p != c:
            for k in range(n):
                a[c, k], a[p, k] = a[p, k], a[c, k]
            b[c], b[p] = b[p], b[c]
        for r in range(c + 1, n):
            m = a[r, c] / a[c, c]
            if m != 0.0:
                for k in range(c + 1, n):
                    a[r, k] -= m * a[c, k]
                b[r] -= m * b[c]
    for i in range(n - 1, -1, -1):
        acc = b[i]
        for k in range(i + 1, n):
            acc -= a[i, k] * b[k]
        b[i] = acc / a[i, i]
    return b


# a group of at least this many vehicles is factorised block by block in a
# minimum-degree order of its vehicle graph (``_block_order``, ``_block_cholesky``):
# a group is chains of followers joined by a few zone pairs, so eliminating 8 x 8
# vehicle blocks costs a fraction of the dense factorisation; below it the dense loop
_BLOCKED_FROM = 6


@_jit
def _block_order(hf: np.ndarray, idx: np.ndarray, nt: int) -> tuple[Any, Any, Any]:
    """The group's vehicles (those of ``idx``, its free variables, vehicle by vehicle)
    in a minimum-degree elimination order of the graph of their nonzero Hessian blocks:
    the variables in that order, the block boundaries, and the filled pattern (which
    blocks of the factor may be nonzero, in the new order)."""
    n = idx.shape[0]
    veh = np.empty(n, dtype=np.int64)
    first = np.empty(n + 1, dtype=np.int64)  # each vehicle's first position in idx
    m = 0
    for p in range(n):
        v = idx[p] // nt
        if m == 0 or v != veh[m - 1]:
            veh[m] = v
            first[m] = p
            m += 1
    first[m] = n
    adj = np.zeros((m, m), dtype=np.bool_)
    for a in range(m):
        for b in range(a):
            nz = False
            for p in range(first[a], first[a + 1]):
                for q in range(first[b], first[b + 1]):
                    if hf[idx[p], idx[q]] != 0.0:
                        nz = True
                        break
                if nz:
                    break
            adj[a, b] = adj[b, a] = nz
    gone = np.zeros(m, dtype=np.bool_)
    order = np.empty(m, dtype=np.int64)
    for step in range(m):
        best, best_deg = -1, m + 1
        for v in range(m):
            if not gone[v]:
                deg = 0
                for u in range(m):
                    deg += adj[v, u] and not gone[u]
                if deg < best_deg:
                    best, best_deg = v, deg
        order[step] = best
        gone[best] = True
        for a in range(m):  # its remaining neighbours become a clique (the fill)
            if adj[best, a] and not gone[a]:
                for b in range(m):
                    if b != a and adj[best, b] and not gone[b]:
                        adj[a, b] = True
    perm = np.empty(n, dtype=np.int64)
    bptr = np.zeros(m + 1, dtype=np.int64)
    for k in range(m):
        v = order[k]
        size = first[v + 1] - first[v]
        for p in range(size):
            perm[bptr[k] + p] = idx[first[v] + p]
        bptr[k + 1] = bptr[k] + size
    pattern = np.zeros((m, m), dtype=np.bool_)
    for i in range(m):
        for k in range(i):
            pattern[i, k] = adj[order[i], order[k]]
    return perm, bptr, pattern


@_jit
def _block_cholesky(a: np.ndarray, bptr: np.ndarray, pattern: np.ndarray) -> bool:
    """``a`` (symmetric, its blocks cut by ``bptr``) replaced in its lower triangle by
    its Cholesky factor, block by block, touching only the blocks ``pattern`` allows
    (the filled pattern of the elimination, so every other block stays zero); False
    when a pivot is not positive."""
    m = bptr.shape[0] - 1
    for k in range(m):
        k0, k1 = bptr[k], bptr[k + 1]
        # the diagonal block, updated already by the earlier columns
        for j in range(k0, k1):
            d = a[j, j]
            for q in range(k0, j):
                d -= a[j, q] * a[j, q]
            if not d > 0.0:
                return False
            d = math.sqrt(d)
            a[j, j] = d
            for i in range(j + 1, k1):
                acc = a[i, j]
                for q in range(k0, j):
                    acc -= a[i, q] * a[j, q]
                a[i, j] = acc / d
        # the blocks below it: L_ik = A_ik L_kk^-T
        for ib in range(k + 1, m):
            if not pattern[ib, k]:
                continue
            for r in range(bptr[ib], bptr[ib + 1]):
                for j in range(k0, k1):
                    acc = a[r, j]
                    for q in range(k0, j):
                        acc -= a[r, q] * a[j, q]
                    a[r, j] = acc / a[j, j]
        # the trailing blocks: A_ij -= L_ik L_jk^T, lower triangle
        for ib in range(k + 1, m):
            if not pattern[ib, k]:
                continue
            for jb in range(k + 1, ib + 1):
                if not pattern[jb, k]:
                    continue
                for r in range(bptr[ib], bptr[ib + 1]):
                    top = bptr[jb + 1] if jb < ib else r + 1
                    for c in range(bptr[jb], top):
                        acc = 0.0
                        for q in range(k0, k1):
                            acc += a[r, q] * a[c, q]
                        a[r, c] -= acc
    return True


@_jit
def _modified_cholesky(
    hf: np.ndarray, idx: np.ndarray, shift0: float, nt: int
) -> tuple[np.ndarray, np.ndarray, float]:
    """The lower Cholesky factor of ``hf[idx, idx] + shift I`` with the smallest shift,
    in x4 steps from ``shift0``, that makes it positive definite (the reference's
    ``_modified_cholesky``), and the order of ``idx`` it is in: a group of
    ``_BLOCKED_FROM`` vehicles or more is reordered and factorised block by block.
    Only the factor's lower triangle is meant (the solves read nothing else)."""
    n = idx.shape[0]
    scale = 0.0
    for p in range(n):
        scale += abs(hf[idx[p], idx[p]])
    scale = max(scale / n, 1e-8)
    if n > (_BLOCKED_FROM - 1) * nt:  # more variables than five vehicles have
        order, bptr, pattern = _block_order(hf, idx, nt)
    else:  # one dense block, in the group's own order
        order, bptr, pattern = idx.copy(), np.array([0, n]), np.zeros((1, 1), np.bool_)
    shift = shift0
    work = np.empty((n, n))
    for _ in range(60):
        for p in range(n):
            for q in range(p + 1):
                work[p, q] = hf[order[p], order[q]]
            work[p, p] += shift
        if _block_cholesky(work, bptr, pattern):
            return work, order, shift
        shift = max(4.0 * shift, 1e-6 * scale)
    raise np.linalg.LinAlgError("could not make the Hessian positive definite")


@_jit
def _factorize(
    hf: np.ndarray, free: np.ndarray, groups: np.ndarray, gptr: np.ndarray, nt: int,
    shift0: float,
) -> tuple[Any, Any, Any, float]:  # fmt: skip
    """Per coupled group, its free variables (``fidx``, cut by ``fptr``) and the
    modified Cholesky factor of their shifted block (stacked in ``factors`` from
    ``foff``); the largest shift any group needed."""
    n_groups = gptr.shape[0] - 1
    fptr = np.zeros(n_groups + 1, dtype=np.int64)
    fidx = np.empty(free.shape[0], dtype=np.int64)
    m = 0
    for gk in range(n_groups):
        for u in range(gptr[gk], gptr[gk + 1]):
            veh = groups[u]
            for q in range(nt):
                if free[veh * nt + q]:
                    fidx[m] = veh * nt + q
                    m += 1
        fptr[gk + 1] = m
    foff = np.zeros(n_groups + 1, dtype=np.int64)
    for gk in range(n_groups):
        size = fptr[gk + 1] - fptr[gk]
        foff[gk + 1] = foff[gk] + size * size
    factors = np.empty(foff[n_groups])
    shift = 0.0
    for gk in range(n_groups):
        size = fptr[gk + 1] - fptr[gk]
        if size:
            sub = fidx[fptr[gk] : fptr[gk + 1]].copy()  # contiguous: one specialisation
            lf, order, sh = _modified_cholesky(hf, sub, shift0, nt)
            # element by element: numba's generic slice assignment costs seconds to compile
            for p in range(size):
                fidx[fptr[gk] + p] = order[p]  # the factor's order of the variables
                for q in range(size):
                    factors[foff[gk] + p * size + q] = lf[p, q]
            shift = max(shift, sh)
    out = np.empty(m, dtype=np.int64)
    for p in range(m):
        out[p] = fidx[p]
    return out, fptr, (factors, foff), shift


@_jit
def _newton_direction(
    g: np.ndarray, hf: np.ndarray, free: np.ndarray, hold: np.ndarray, fac: Any
) -> np.ndarray:
    """The step ``-(H + shift I)^-1 g`` on the free variables (the reference's
    ``_Factor.solve``): each uncoupled vehicle's own block solved on its free and not
    held variables, each group through its factor, its held variables fixed at zero by
    the bordered solve ``x = y + W lam`` (none held: the plain Newton step).  ``fac``: the
    uncoupled vehicles, the steps, and the groups' factorisation (``_factorize``)."""
    singles, nt, fidx, fptr, factors, foff = fac
    d = np.zeros(g.shape[0])
    for s in singles:
        base = s * nt
        cnt = 0
        sel = np.empty(nt, dtype=np.int64)
        for q in range(nt):
            if free[base + q] and not hold[base + q]:
                sel[cnt] = base + q
                cnt += 1
        if cnt:
            blk = np.empty((cnt, cnt))
            rhs = np.empty(cnt)
            for p in range(cnt):
                rhs[p] = -g[sel[p]]
                for q in range(cnt):
                    blk[p, q] = hf[sel[p], sel[q]]
            sol = _lu_solve(blk, rhs)
            for p in range(cnt):
                d[sel[p]] = sol[p]
    for gk in range(fptr.shape[0] - 1):
        lo_, hi_ = fptr[gk], fptr[gk + 1]
        size = hi_ - lo_
        if size == 0:
            continue
        idx = fidx[lo_:hi_]
        lf = factors[foff[gk] : foff[gk + 1]].reshape(size, size)
        rhs = np.empty(size)
        for p in range(size):
            rhs[p] = -g[idx[p]]
        y = _cho_solve(lf, rhs)
        npos = 0
        pos = np.empty(size, dtype=np.int64)
        for p in range(size):
            if hold[idx[p]]:
                pos[npos] = p
                npos += 1
        if npos:
            w = np.empty((size, npos))
            e = np.zeros(size)
            for c in range(npos):
                e[:] = 0.0
                e[pos[c]] = 1.0
                w[:, c] = _cho_solve(lf, e)
            wp = np.empty((npos, npos))
            yp = np.empty(npos)
            for r in range(npos):
                yp[r] = y[pos[r]]
                for c in range(npos):
                    wp[r, c] = w[pos[r], c]
            lam = _lu_solve(wp, yp)
            for p in range(size):
                acc = 0.0
                for c in range(npos):
                    acc += w[p, c] * lam[c]
                y[p] -= acc
            for c in range(npos):
                y[pos[c]] = 0.0
        for p in range(size):
            d[idx[p]] = y[p]
    return d


@_jit
def _objective(x: np.ndarray, n: int, nt: int, oargs: Any) -> tuple[float, np.ndarray]:
    shared, rho, a_prev, wj, w3, lin, consts, stats = oargs
    f, g = _objective_kernel(x.reshape(n, nt), shared, rho, a_prev, wj, w3, lin, consts, stats)
    return f, g.ravel()


@_jit
def _line_search(
    x: np.ndarray, f: float, g: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray,
    limit: int, c1: float, max_step: float, n: int, nt: int, oargs: Any,
) -> tuple[bool, np.ndarray, float, np.ndarray, int, int]:  # fmt: skip
    """Armijo backtracking along the projected path (the reference's ``_line_search``):
    (found, new point, its value and gradient, halvings, evaluations spent)."""
    big = 0.0
    for p in range(d.shape[0]):
        big = max(big, abs(d[p]))
    if big == 0.0:
        return False, x, f, g, 0, 0
    step = min(1.0, max_step / big)
    xn = np.empty(x.shape[0])
    for k in range(limit):
        decrease = 0.0
        for p in range(x.shape[0]):
            xn[p] = min(max(x[p] + step * d[p], lo[p]), hi[p])
            decrease += g[p] * (xn[p] - x[p])
        if decrease >= 0.0:
            return False, x, f, g, 0, k
        fn, gn = _objective(xn, n, nt, oargs)
        if fn <= f + c1 * decrease:
            return True, xn, fn, gn, k, k + 1
        step *= 0.5
    return False, x, f, g, 0, limit


@_jit
def _newton_loop(
    x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, n: int, nt: int, oargs: Any, hargs: Any,
    singles: np.ndarray, groups: np.ndarray, gptr: np.ndarray, iopts: np.ndarray,
    fopts: np.ndarray, t0: float, clock: np.ndarray,
) -> tuple[np.ndarray, int, int, int, float]:  # fmt: skip
    """The reference's ``projected_newton`` loop with its ``_NewtonModel``: returns the
    last iterate, iterations, evaluations, status and the model's final damping."""
    maxiter, window, max_backtracks = iopts[0], iopts[1], iopts[2]
    lm_retries, hessian_every, hold_outward = iopts[3], iopts[4], iopts[5] != 0
    gtol, ftol, c1, max_step = fopts[0], fopts[1], fopts[2], fopts[3]
    damp0, lm_relax, deadline, budget_end = fopts[4], fopts[5], fopts[6], fopts[7]  # inf: none
    shared_h, rho_h, ms_end, self_hessian, convex = hargs
    nvar = x0.shape[0]
    x = np.empty(nvar)
    for p in range(nvar):
        x[p] = min(max(x0[p], lo[p]), hi[p])
    f, g = _objective(x, n, nt, oargs)
    nfev = 1
    # the Newton model's state
    scale = np.ones(nvar)
    shift = damp = damp0
    have_factor = False
    fac_free = np.zeros(nvar, dtype=np.bool_)
    hf = np.zeros((nvar, nvar))
    fidx = np.zeros(0, dtype=np.int64)
    fptr = np.zeros(1, dtype=np.int64)
    factors = np.zeros(0)
    foff = np.zeros(1, dtype=np.int64)
    fac_shift = 0.0
    age, last_full, newton = 0, True, False
    history = np.empty(maxiter + 1)
    history[0] = f
    nhist = 1
    status, nit = 1, 0
    t_iter = t0
    free = np.empty(nvar, dtype=np.bool_)
    out = np.empty(nvar, dtype=np.bool_)
    nohold = np.zeros(nvar, dtype=np.bool_)
    # the line searches' tries: the Newton step's at most 3 (cut twice), the fallback's
    # max_backtracks; read from one array so that both calls are one specialisation
    tries = np.array([3, max_backtracks], dtype=np.int64)
    for it in range(1, maxiter + 1):
        nit = it
        t_last = t_iter
        t_iter = _now(clock)
        if t_iter >= deadline or (it > 1 and t_iter + (t_iter - t_last) >= deadline):
            nit = it - 1  # this one was not run
            status = 2
            break
        pgmax = 0.0
        for p in range(nvar):
            pgmax = max(pgmax, abs(x[p] - min(max(x[p] - g[p], lo[p]), hi[p])))
        if pgmax <= gtol:  # Eq. 18
            status = 0
            break
        for p in range(nvar):
            free[p] = not ((x[p] <= lo[p] and g[p] > 0) or (x[p] >= hi[p] and g[p] < 0))
        # the Newton step: a fresh Hessian unless a chord step may reuse the factor
        same_free = have_factor
        if have_factor:
            for p in range(nvar):
                if free[p] != fac_free[p]:
                    same_free = False
                    break
        if not have_factor or age >= hessian_every or not same_free or not last_full:
            hf = _hessian_kernel(x.reshape(n, nt), shared_h, rho_h, ms_end, self_hessian, convex)
            fidx, fptr, (factors, foff), fac_shift = _factorize(hf, free, groups, gptr, nt, damp)
            fac_free[:] = free
            have_factor = True
            for p in range(nvar):
                scale[p] = max(hf[p, p], 1e-8)
            age = 0
        newton = False
        found = False
        xn, fn, gn, cuts = x, f, g, 0
        fac = (singles, nt, fidx, fptr, factors, foff)
        for attempt in range(lm_retries + 1):
            d = _newton_direction(g, hf, fac_free, nohold, fac)
            any_out = False
            for p in range(nvar):
                out[p] = fac_free[p] and (
                    (x[p] <= lo[p] and d[p] < 0) or (x[p] >= hi[p] and d[p] > 0)
                )
                any_out = any_out or out[p]
            if hold_outward and any_out:
                d = _newton_direction(g, hf, fac_free, out, fac)
            found, xn, fn, gn, cuts, spent = _line_search(
                x, f, g, d, lo, hi, tries[0], c1, max_step, n, nt, oargs
            )
            nfev += spent
            if found or attempt == lm_retries:
                newton = found
                break
            mean_scale = 0.0
            for p in range(nvar):
                mean_scale += scale[p]
            stiffer = max(4.0 * fac_shift, 1e-2 * (mean_scale / nvar))
            fidx, fptr, (factors, foff), fac_shift = _factorize(
                hf, fac_free, groups, gptr, nt, stiffer
            )
            fac = (singles, nt, fidx, fptr, factors, foff)
        shift = fac_shift
        age += 1
        if not found:
            # the projection bent the step into an ascent: the diagonally scaled gradient
            sd = np.empty(nvar)
            for p in range(nvar):
                sd[p] = -g[p] / scale[p] if free[p] else 0.0
            found, xn, fn, gn, cuts, spent = _line_search(
                x, f, g, sd, lo, hi, tries[1], c1, max_step, n, nt, oargs
            )
            nfev += spent
        if not found:
            status = 4
            break
        # the Levenberg-Marquardt damping after a step taken
        if age == 1:
            if not newton:
                damp = 4.0 * max(shift, 1e-3)
            elif cuts == 0:
                damp = lm_relax * shift
            else:
                damp = max(shift, 1e-3) * 2.0**cuts
        last_full = cuts == 0
        history[nhist] = fn
        nhist += 1
        stalled = nhist > window and history[nhist - window - 1] - fn <= ftol * max(1.0, abs(fn))
        x, f, g = xn, fn, gn
        if stalled:
            status = 3
            break
        if _now(clock) >= budget_end:
            status = 2
            break
    return x, nit, nfev, status, damp


def objective_args(problem: Problem) -> tuple[Any, ...]:
    """What the compiled objective (``_objective``) reads of ``problem``."""
    return (
        _shared(problem),
        float(problem.params.penalty),
        problem.a_prev,
        problem.wj_disc,
        problem.w3_disc,
        problem.lin_self,
        np.array([problem.self_const, problem.ttcp_const]),
        np.empty(4),  # the kernel's report, unread here
    )


@_jit
def evaluate_repeatedly(x: np.ndarray, n: int, nt: int, oargs: Any, repeats: int) -> float:
    """The compiled objective at ``x`` ``repeats`` times, as the loop calls it (what one
    evaluation costs inside compiled code, without a Python call's overhead: the
    benchmark's unit); returns the sum of the values, so that none is optimised away."""
    total = 0.0
    for _ in range(repeats):
        total += _objective(x, n, nt, oargs)[0]
    return total


def _group_arrays(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """The problem's coupled groups as one index array cut by a pointer array."""
    sizes = [len(grp) for grp in problem.groups]
    gptr = np.zeros(len(sizes) + 1, dtype=np.int64)
    gptr[1:] = np.cumsum(sizes)
    flat = (
        np.concatenate([np.asarray(grp, dtype=np.int64) for grp in problem.groups])
        if sizes
        else np.zeros(0, dtype=np.int64)
    )
    return flat, gptr


def newton_exact(
    problem: Problem, x0: np.ndarray, opts: Any, t0: float
) -> tuple[np.ndarray, int, int, int, float]:
    """Run the compiled loop on ``problem`` from ``x0`` with ``opts``
    (``ProjectedNewtonOptions``, ``hessian="exact"``) begun at ``t0``
    (``time.perf_counter()``): (last iterate, iterations, evaluations, status, damping)."""
    n, nt = problem.n_vehicles, problem.horizon.steps
    oargs = objective_args(problem)
    hargs = (oargs[0], float(problem.params.penalty), problem.horizon.ms_end,
             problem.self_hessian, bool(opts.convex))  # fmt: skip
    groups, gptr = _group_arrays(problem)
    iopts = np.array(
        [opts.maxiter, opts.stall_window, opts.max_backtracks, opts.lm_retries,
         opts.hessian_every, int(opts.hold_outward)], dtype=np.int64,
    )  # fmt: skip
    budget = opts.time_budget_s
    fopts = np.array(
        [opts.gtol, opts.ftol, opts.c1, opts.max_step_mps2, opts.damp0, opts.lm_relax,
         math.inf if opts.deadline is None else opts.deadline,
         math.inf if budget is None else t0 + budget],
    )  # fmt: skip
    x, nit, nfev, status, damp = _newton_loop(
        np.ascontiguousarray(x0, dtype=float).ravel(),
        np.ascontiguousarray(problem.lower, dtype=float).ravel(),
        np.ascontiguousarray(problem.upper, dtype=float).ravel(),
        n, nt, oargs, hargs, np.asarray(problem.singles, dtype=np.int64), groups, gptr,
        iopts, fopts, float(t0), np.zeros(2, dtype=np.int64),
    )  # fmt: skip
    return x, int(nit), int(nfev), int(status), float(damp)
