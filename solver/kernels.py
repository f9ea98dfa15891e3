"""Compiled hot path: the objective and its gradient as one numba kernel.

:func:`utility._core` is the reference: vectorised numpy, each line one or two numpy
calls.  On this problem's small arrays (an 8-vehicle evaluation touches a few hundred
numbers) its cost is the calls' overhead, not arithmetic; the same formulas written as
loops and compiled cost a tenth of it (figures: docs/performance.md, "The compiled
kernels").  The kernel reproduces the reference to rounding
(``tests/solver/test_kernels.py``), term by term: self reward, speed residuals
(``reverse_weight`` below zero), zone co-occupancy (parabola clearances, harmonic-mean
depth), the TTCP group reward at step ends, and the follow residuals with their soft
windows.

Compiled on first use and cached next to this file (``NUMBA_CACHE_DIR`` moves it).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from solver.problem import Problem

__all__ = ["hessian_matrix", "objective_and_gradient"]

_jit = njit(cache=True, nogil=True)  # compiled on first use, cached beside this file


@_jit
def _rollout(
    a: np.ndarray, base_sub: np.ndarray, ms_sub: np.ndarray, base_v: np.ndarray, mv_end: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Arc length on the sub-grid (N, K) and speed at step ends (N, T)."""
    n, t = a.shape
    s = base_sub.copy()
    v = base_v.copy()
    for i in range(n):
        for k in range(ms_sub.shape[0]):
            acc = 0.0
            for q in range(t):
                acc += a[i, q] * ms_sub[k, q]
            s[i, k] += acc
        for p in range(t):
            acc = 0.0
            for q in range(t):
                acc += a[i, q] * mv_end[p, q]
            v[i, p] += acc
    return s, v


@_jit
def _clearance(s: float, z_in: float, z_out: float) -> tuple[float, float]:
    """``problem.zone_clearance``: the parabola clearance and its slope d m / d s."""
    mid, half = 0.5 * (z_in + z_out), 0.5 * (z_out - z_in)
    u = s - mid
    return (half * half - u * u) / (2.0 * half), -u / half


@_jit
def _pair_ttcp(
    d_i: float, d_j: float, v_i: float, v_j: float, prm: np.ndarray
) -> tuple[float, float, float, float, float, float, float]:
    """The TTCP gap of a pair at a step end: (den_i, den_j, x, sa, th, gate_i, gate_j)."""
    v_eps2, abs_delta, cap, pass_gate = prm[0], prm[1], prm[2], prm[3]
    den_i = math.sqrt(v_i * v_i + v_eps2)
    den_j = math.sqrt(v_j * v_j + v_eps2)
    x = d_i / den_i - d_j / den_j
    sa = math.sqrt(x * x + abs_delta * abs_delta)
    th = math.tanh((sa - abs_delta) / cap)
    gate_i = 1.0 / (1.0 + math.exp(-d_i / pass_gate))
    gate_j = 1.0 / (1.0 + math.exp(-d_j / pass_gate))
    return den_i, den_j, x, sa, th, gate_i, gate_j


@_jit
def _follow_window(
    c_i: float, c_j: float, lo: float, hi: float, inv_gate: float, gap: float
) -> tuple[float, float, float, float]:
    """``utility.follow_window`` for one sample: (gate, d gate / d lead, delta, shortfall)."""
    lead = max(c_i, c_j)
    e1 = 1.0 / (1.0 + math.exp(-(lead - lo) * inv_gate))
    e2 = 1.0 / (1.0 + math.exp(-(hi - lead) * inv_gate))
    gate = e1 * e2
    delta = c_i - c_j
    return gate, gate * (e2 - e1) * inv_gate, delta, max(gap - abs(delta), 0.0)


@_jit
def _objective_kernel(  # the problem's arrays, flat for the compiler (``shared``: see _shared)
    a: np.ndarray,
    shared: tuple[Any, ...],
    rho: float,
    a_prev: np.ndarray,
    wj: np.ndarray,
    w3: np.ndarray,
    lin: np.ndarray,
    consts: np.ndarray,
    stats: np.ndarray,
) -> tuple[float, np.ndarray]:
    """``F = -S + rho * penalty`` and its gradient; ``stats`` gets (S, penalty, largest
    residual, the TTCP term of S), what a result reports besides."""
    base_sub, ms_sub, base_v, mv_end, zi, zj, zone, w_pair, fi, fj, follow, substeps, prm = shared
    n, t = a.shape
    k_sub = ms_sub.shape[0]
    cap, pass_gate, v_max, reverse_weight = prm[2], prm[3], prm[4], prm[5]
    inv_gate = prm[6]
    s, v = _rollout(a, base_sub, ms_sub, base_v, mv_end)
    g = np.zeros((n, t))
    gs = np.zeros((n, k_sub))  # d F / d s on the sub-grid
    gv = np.zeros((n, t))  # d F / d v at step ends
    pot = consts[0] + consts[1]  # self-reward constant, the pairs' cap
    pen = 0.0
    worst = 0.0  # the largest residual [m or m/s]
    ttcp = consts[1]
    # self reward and speed residuals
    for i in range(n):
        for q in range(t):
            da = a[i, q] - (a_prev[i] if q == 0 else a[i, q - 1])
            pot += lin[i, q] * a[i, q] - w3[i, q] * a[i, q] * a[i, q] - wj[i, q] * da * da
            g[i, q] += -lin[i, q] + 2.0 * w3[i, q] * a[i, q] + 2.0 * wj[i, q] * da
            if q > 0:
                g[i, q - 1] -= 2.0 * wj[i, q] * da
            over = v[i, q] - v_max
            if over > 0.0:
                pen += over * over
                gv[i, q] += 2.0 * rho * over
                worst = max(worst, over)
            if v[i, q] < 0.0:
                pen += reverse_weight * v[i, q] * v[i, q]
                worst = max(worst, -v[i, q])
                gv[i, q] += 2.0 * rho * reverse_weight * v[i, q]
    # zone rows (in, out on i's path, in, out on j's, slack, cp_i, cp_j): co-occupancy on
    # the sub-grid, group reward at step ends
    for r in range(zi.shape[0]):
        i, j = zi[r], zj[r]
        for k in range(k_sub):
            m_i, slope_i = _clearance(s[i, k], zone[r, 0], zone[r, 1])
            m_j, slope_j = _clearance(s[j, k], zone[r, 2], zone[r, 3])
            if m_i > 0.0 and m_j > 0.0:
                total = m_i + m_j
                res = 2.0 * m_i * m_j / total - zone[r, 4]
                if res > 0.0:
                    pen += res * res
                    worst = max(worst, res)
                    gz = 2.0 * rho * res
                    gs[i, k] += gz * 2.0 * (m_j / total) ** 2 * slope_i
                    gs[j, k] += gz * 2.0 * (m_i / total) ** 2 * slope_j
        for p in range(t):
            k = substeps * (p + 1) - 1
            d_i, d_j = zone[r, 5] - s[i, k], zone[r, 6] - s[j, k]
            v_i, v_j = v[i, p], v[j, p]
            den_i, den_j, x, sa, th, gate_i, gate_j = _pair_ttcp(d_i, d_j, v_i, v_j, prm)
            gg = gate_i * gate_j
            capm = cap * th - cap
            wt = w_pair[r, p]
            pot += wt * gg * capm
            ttcp += wt * gg * capm
            dr_dx = wt * gg * (1.0 - th * th) * (x / sa)
            dx_i = dr_dx / den_i
            dx_j = -dr_dx / den_j
            wcap = wt * capm
            gs[i, k] += dx_i + gate_j * wcap * gate_i * (1.0 - gate_i) / pass_gate
            gs[j, k] += dx_j + gate_i * wcap * gate_j * (1.0 - gate_j) / pass_gate
            gv[i, p] += dx_i * d_i * v_i / (den_i * den_i)
            gv[j, p] += dx_j * d_j * v_j / (den_j * den_j)
    # follow rows (offset i, offset j, window lo, hi, slack, gap): the gap in the shared
    # coordinate while the leader is inside the window
    for r in range(fi.shape[0]):
        i, j = fi[r], fj[r]
        for k in range(k_sub):
            c_i, c_j = s[i, k] - follow[r, 0], s[j, k] - follow[r, 1]
            if max(follow[r, 5] - abs(c_i - c_j), 0.0) <= follow[r, 4]:
                continue  # the gap holds within the slack: gate <= 1 leaves no residual
            gate, dgate, delta, short = _follow_window(
                c_i, c_j, follow[r, 2], follow[r, 3], inv_gate, follow[r, 5]
            )
            res = gate * short - follow[r, 4]
            if res > 0.0:
                pen += res * res
                worst = max(worst, res)
                gf = 2.0 * rho * res
                sign = 1.0 if delta > 0.0 else (-1.0 if delta < 0.0 else 0.0)
                g_gap = gf * gate * (1.0 if short > 0.0 else 0.0) * sign
                g_lead = gf * short * dgate
                if c_i >= c_j:
                    gs[i, k] += g_lead - g_gap
                    gs[j, k] += g_gap
                else:
                    gs[i, k] -= g_gap
                    gs[j, k] += g_gap + g_lead
    # back to the accelerations through the (affine) kinematics
    for i in range(n):
        for q in range(t):
            acc = 0.0
            for p in range(t):
                acc += gv[i, p] * mv_end[p, q]
            for k in range(k_sub):
                acc += gs[i, k] * ms_sub[k, q]
            g[i, q] += acc
    stats[0], stats[1], stats[2], stats[3] = pot, pen, worst, ttcp
    return -pot + pen * rho, g


def _shared(problem: Problem) -> tuple[Any, ...]:
    """What both kernels read of the problem (``Problem.k_*`` are packed for them)."""
    h = problem.horizon
    return (
        problem.base_sub,
        h.ms_sub,
        problem.base_v,
        h.mv_end,
        problem.zi,
        problem.zj,
        problem.k_zone,
        problem.w_pair_disc,
        problem.fi,
        problem.fj,
        problem.k_follow,
        h.substeps,
        problem.k_params,
    )


def objective_and_gradient(
    problem: Problem, a: np.ndarray, constraints: bool = True, stats: np.ndarray | None = None
) -> tuple[float, np.ndarray]:
    """``F = -S + penalty`` (or ``-S`` alone) and its gradient (N, T), compiled; a
    ``stats`` array of 4 gets S, the unweighted penalty, the largest residual [m or
    m/s] and the TTCP term of S."""
    f, g = _objective_kernel(
        np.ascontiguousarray(a, dtype=float),
        _shared(problem),
        problem.params.penalty if constraints else 0.0,
        problem.a_prev,
        problem.wj_disc,
        problem.w3_disc,
        problem.lin_self,
        np.array([problem.self_const, problem.ttcp_const]),
        np.empty(4) if stats is None else stats,
    )
    return float(f), g


@_jit
def _add_outer(
    h: np.ndarray, a: int, b: int, c: float, u: np.ndarray, w: np.ndarray, width: int
) -> None:
    """``H[a-block, b-block] += c * outer(u, w)`` in the (N*T, N*T) matrix, for ``u`` and
    ``w`` zero beyond their first ``width`` entries (the rollout is causal: a state at
    step p depends on the accelerations of steps 0..p only)."""
    t = u.shape[0]
    for x in range(width):
        cu = c * u[x]
        for y in range(width):
            h[a * t + x, b * t + y] += cu * w[y]


@_jit
def _add_pair(
    h: np.ndarray, i: int, j: int, c_ii: float, c_jj: float, c_ij: float, u: np.ndarray,
    width: int,
) -> None:  # fmt: skip
    """A Gauss-Newton pair term: ``[c_ii c_ij; c_ij c_jj]`` times ``outer(u, u)``."""
    _add_outer(h, i, i, c_ii, u, u, width)
    _add_outer(h, j, j, c_jj, u, u, width)
    _add_outer(h, i, j, c_ij, u, u, width)
    _add_outer(h, j, i, c_ij, u, u, width)


@_jit
def _add_pair4(
    h: np.ndarray, i: int, j: int, m4: np.ndarray, us: np.ndarray, uv: np.ndarray, width: int
) -> None:
    """``H += R^T m4 R`` for the rows ``R = [us (s_i), uv (v_i), us (s_j), uv (v_j)]`` in
    the blocks of vehicles ``i`` and ``j``: the sixteen outer products of the 4 x 4
    matrix, each entry summed once (``m4`` symmetric), for rows zero beyond their first
    ``width`` entries."""
    t = us.shape[0]
    for x in range(width):
        sx, vx = us[x], uv[x]
        for y in range(width):
            sy, vy = us[y], uv[y]
            ss, sv, vs, vv = sx * sy, sx * vy, vx * sy, vx * vy
            h[i * t + x, i * t + y] += m4[0, 0] * ss + m4[0, 1] * (sv + vs) + m4[1, 1] * vv
            h[j * t + x, j * t + y] += m4[2, 2] * ss + m4[2, 3] * (sv + vs) + m4[3, 3] * vv
            c = m4[0, 2] * ss + m4[0, 3] * sv + m4[1, 2] * vs + m4[1, 3] * vv
            h[i * t + x, j * t + y] += c
            h[j * t + y, i * t + x] += c


@_jit
def _clip_psd4(m: np.ndarray, work: np.ndarray, vec: np.ndarray) -> None:
    """``m`` (4 x 4, symmetric) replaced by its positive eigen-part, in place.

    Cyclic Jacobi rotations: for a 4 x 4 matrix a handful of sweeps reach rounding, and
    without a LAPACK call per matrix (about 40 per 8-vehicle Hessian).
    """
    scale = 0.0
    for x in range(4):
        for y in range(4):
            work[x, y] = m[x, y]
            vec[x, y] = 1.0 if x == y else 0.0
            scale = max(scale, abs(m[x, y]))
    if scale == 0.0:
        return
    for _ in range(30):
        off = 0.0
        for x in range(3):
            for y in range(x + 1, 4):
                off = max(off, abs(work[x, y]))
        if off <= 1e-17 * scale:
            break
        for p in range(3):
            for q in range(p + 1, 4):
                apq = work[p, q]
                if abs(apq) <= 1e-300:
                    continue
                theta = (work[q, q] - work[p, p]) / (2.0 * apq)
                t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(4):
                    wkp, wkq = work[k, p], work[k, q]
                    work[k, p] = c * wkp - s * wkq
                    work[k, q] = s * wkp + c * wkq
                for k in range(4):
                    wpk, wqk = work[p, k], work[q, k]
                    work[p, k] = c * wpk - s * wqk
                    work[q, k] = s * wpk + c * wqk
                for k in range(4):
                    vkp, vkq = vec[k, p], vec[k, q]
                    vec[k, p] = c * vkp - s * vkq
                    vec[k, q] = s * vkp + c * vkq
    for x in range(4):
        for y in range(4):
            acc = 0.0
            for e in range(4):
                if work[e, e] > 0.0:
                    acc += vec[x, e] * work[e, e] * vec[y, e]
            m[x, y] = acc


@_jit
def _hessian_kernel(  # the problem's arrays, flat for the compiler (``shared``: see _shared)
    a: np.ndarray,
    shared: tuple[Any, ...],
    rho: float,
    ms_end: np.ndarray,
    self_hessian: np.ndarray,
    convex: bool,
) -> np.ndarray:
    base_sub, ms_sub, base_v, mv_end, zi, zj, zone, w_pair, fi, fj, follow, substeps, prm = shared
    n, t = a.shape
    k_sub = ms_sub.shape[0]
    v_eps2, abs_delta, cap, pass_gate = prm[0], prm[1], prm[2], prm[3]
    v_max, reverse_weight, two_rho = prm[4], prm[5], 2.0 * rho
    inv_gate = prm[6]
    s, v = _rollout(a, base_sub, ms_sub, base_v, mv_end)
    h = np.zeros((n * t, n * t))
    # self terms (exact, constant) and speed residuals (exact)
    for i in range(n):
        for q1 in range(t):
            for q2 in range(t):
                h[i * t + q1, i * t + q2] += self_hessian[i, q1, q2]
        for p in range(t):
            w_v = (v[i, p] > v_max) + reverse_weight * (v[i, p] < 0.0)
            if w_v > 0.0:
                _add_outer(h, i, i, two_rho * w_v, mv_end[p], mv_end[p], p + 1)
    m4 = np.zeros((4, 4))
    work4 = np.zeros((4, 4))
    vec4 = np.zeros((4, 4))
    for r in range(zi.shape[0]):
        i, j = zi[r], zj[r]
        # co-occupancy: Gauss-Newton on the harmonic-mean depth
        for k in range(k_sub):
            m_i, slope_i = _clearance(s[i, k], zone[r, 0], zone[r, 1])
            m_j, slope_j = _clearance(s[j, k], zone[r, 2], zone[r, 3])
            if m_i > 0.0 and m_j > 0.0:
                total = m_i + m_j
                if 2.0 * m_i * m_j / total > zone[r, 4]:
                    r_i = 2.0 * (m_j / total) ** 2 * slope_i
                    r_j = 2.0 * (m_i / total) ** 2 * slope_j
                    c = two_rho
                    width = k // substeps + 1
                    _add_pair(
                        h, i, j, c * r_i * r_i, c * r_j * r_j, c * r_i * r_j, ms_sub[k], width
                    )
        # group reward: exact second derivatives in (s_i, v_i, s_j, v_j) at step ends
        for p in range(t):
            k = substeps * (p + 1) - 1
            d_i, d_j = zone[r, 5] - s[i, k], zone[r, 6] - s[j, k]
            v_i, v_j = v[i, p], v[j, p]
            den_i, den_j, x, sa, th, g_i, g_j = _pair_ttcp(d_i, d_j, v_i, v_j, prm)
            den3_i, den3_j = den_i**3, den_j**3
            # x = T_i - T_j and its derivatives in (d, v) of each vehicle
            xd_i, xd_j = 1.0 / den_i, -1.0 / den_j
            xv_i, xv_j = -d_i * v_i / den3_i, d_j * v_j / den3_j
            xdv_i, xdv_j = -v_i / den3_i, v_j / den3_j
            xvv_i = -d_i * (v_eps2 - 2.0 * v_i * v_i) / (den3_i * den_i * den_i)
            xvv_j = d_j * (v_eps2 - 2.0 * v_j * v_j) / (den3_j * den_j * den_j)
            phi1 = 1.0 - th * th
            psi = cap * th - cap
            y1 = x / sa
            psi1 = phi1 * y1
            psi2 = (-2.0 * th * phi1 / cap) * y1 * y1 + phi1 * abs_delta**2 / (sa * sa * sa)
            g1_i, g1_j = g_i * (1.0 - g_i) / pass_gate, g_j * (1.0 - g_j) / pass_gate
            g2_i = g1_i * (1.0 - 2.0 * g_i) / pass_gate
            g2_j = g1_j * (1.0 - 2.0 * g_j) / pass_gate
            gg = g_i * g_j
            gd_i, gd_j = g1_i * g_j, g1_j * g_i
            w = -w_pair[r, p]  # F = -S
            hdd_i = gg * psi2 * xd_i * xd_i + psi * g2_i * g_j + 2.0 * psi1 * gd_i * xd_i
            hdv_i = gg * psi2 * xd_i * xv_i + gg * psi1 * xdv_i + psi1 * gd_i * xv_i
            hvv_i = gg * psi2 * xv_i * xv_i + gg * psi1 * xvv_i
            hdd_j = gg * psi2 * xd_j * xd_j + psi * g2_j * g_i + 2.0 * psi1 * gd_j * xd_j
            hdv_j = gg * psi2 * xd_j * xv_j + gg * psi1 * xdv_j + psi1 * gd_j * xv_j
            hvv_j = gg * psi2 * xv_j * xv_j + gg * psi1 * xvv_j
            c_dd = gg * psi2 * xd_i * xd_j + psi * g1_i * g1_j + psi1 * (gd_i * xd_j + gd_j * xd_i)
            c_dv = gg * psi2 * xd_i * xv_j + psi1 * gd_i * xv_j
            c_vd = gg * psi2 * xv_i * xd_j + psi1 * gd_j * xv_i
            c_vv = gg * psi2 * xv_i * xv_j
            # (s, v) coordinates: d = cp - s flips the sign of every s derivative once
            m4[0, 0], m4[0, 1], m4[1, 1] = w * hdd_i, -w * hdv_i, w * hvv_i
            m4[2, 2], m4[2, 3], m4[3, 3] = w * hdd_j, -w * hdv_j, w * hvv_j
            m4[0, 2], m4[0, 3], m4[1, 2], m4[1, 3] = w * c_dd, -w * c_dv, -w * c_vd, w * c_vv
            for x1 in range(4):
                for y1 in range(x1):
                    m4[x1, y1] = m4[y1, x1]
            if convex:  # the pair's curvature clipped to its positive eigen-part
                _clip_psd4(m4, work4, vec4)
            _add_pair4(h, i, j, m4, ms_end[p], mv_end[p], p + 1)
    # follow rows: Gauss-Newton (the soft window's own curvature dropped)
    for r in range(fi.shape[0]):
        i, j = fi[r], fj[r]
        for k in range(k_sub):
            c_i, c_j = s[i, k] - follow[r, 0], s[j, k] - follow[r, 1]
            if max(follow[r, 5] - abs(c_i - c_j), 0.0) <= follow[r, 4]:
                continue  # the gap holds within the slack: gate <= 1 leaves no residual
            gate, dgate, delta, short = _follow_window(
                c_i, c_j, follow[r, 2], follow[r, 3], inv_gate, follow[r, 5]
            )
            if gate * short > follow[r, 4]:
                sign = 1.0 if delta > 0.0 else (-1.0 if delta < 0.0 else 0.0)
                sg = sign * (1.0 if short > 0.0 else 0.0)
                d_lead = short * dgate
                lead_i = c_i >= c_j
                r_i = (d_lead if lead_i else 0.0) - gate * sg
                r_j = gate * sg + (0.0 if lead_i else d_lead)
                c = two_rho
                width = k // substeps + 1
                _add_pair(h, i, j, c * r_i * r_i, c * r_j * r_j, c * r_i * r_j, ms_sub[k], width)
    return h


def hessian_matrix(problem: Problem, a: np.ndarray, convex: bool) -> np.ndarray:
    """The (N*T, N*T) Hessian of ``F`` at ``a`` (N, T), compiled; see
    :func:`curvature.hessian` for what is exact and what is Gauss-Newton."""
    h = _hessian_kernel(
        np.ascontiguousarray(a, dtype=float),
        _shared(problem),
        problem.params.penalty,
        problem.horizon.ms_end,
        problem.self_hessian,
        convex,
    )
    return np.asarray(h)
