"""Second derivatives of the objective ``F = -S + penalty`` for the Newton-type solver.

The Hessian is assembled from the problem's structure in a (N, N, T, T) block layout,
with every sum over samples done as one matrix product against precomputed tables of
outer products of the kinematic rows:

* self terms (comfort, smoothness): exact and constant per vehicle;
* speed residuals: exact (linear in ``a`` on each piece, so ``2 rho grad r grad r^T``
  is their whole curvature); zone residuals Gauss-Newton (the curvature of the
  clearance parabola and of ``problem.zone_depth``'s harmonic mean is dropped);
* follow residuals: Gauss-Newton (the curvature of the soft window gate is dropped);
* the group reward (TTCP, Eq. 3): exact second derivatives of ``r(d_i, v_i, d_j, v_j)``
  at every step end, mapped through the kinematics.  This part is indefinite — near
  equal arrival times the potential rewards moving apart either way — so the solver
  shifts the matrix to positive definite before solving.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import expit

from solver.kernels import hessian_matrix
from solver.model import Horizon
from solver.problem import Problem, zone_clearance, zone_depth
from solver.utility import follow_window

__all__ = ["hessian", "hessian_reference"]


@dataclass(frozen=True)
class _Tables:
    q_sub: np.ndarray  # (K, T*T): outer(ms_sub[k], ms_sub[k])
    q_v: np.ndarray  # (T, T*T): outer(mv_end[t], mv_end[t])
    p_ss: np.ndarray  # (T, T*T): outer(ms_end[t], ms_end[t])
    p_sv_sym: np.ndarray  # (T, T*T): outer(ms, mv) + outer(mv, ms)
    cross: np.ndarray  # (4T, T*T): [ss; sv; vs; vv] for the (i, j) blocks


_CACHE: dict[int, tuple[Horizon, _Tables]] = {}


def _tables(h: Horizon) -> _Tables:
    hit = _CACHE.get(id(h))
    if hit is not None and hit[0] is h:
        return hit[1]
    t = h.steps

    def outer(u: np.ndarray, w: np.ndarray) -> np.ndarray:
        return np.einsum("ka,kb->kab", u, w).reshape(u.shape[0], t * t)

    ms, mv = h.ms_end, h.mv_end
    p_sv = outer(ms, mv)
    p_vs = outer(mv, ms)
    tab = _Tables(
        q_sub=outer(h.ms_sub, h.ms_sub),
        q_v=outer(mv, mv),
        p_ss=outer(ms, ms),
        p_sv_sym=p_sv + p_vs,
        cross=np.concatenate([outer(ms, ms), p_sv, p_vs, outer(mv, mv)]),
    )
    _CACHE[id(h)] = (h, tab)
    return tab


def hessian(problem: Problem, a: np.ndarray, convex: bool = False) -> np.ndarray:
    """The (N*T, N*T) Hessian of ``F`` at ``a`` (exact but for the Gauss-Newton parts),
    compiled (``solver.kernels``; :func:`hessian_reference` is its numpy reference).

    With ``convex`` every pair's TTCP curvature (a 4 x 4 matrix per step end in
    ``(s_i, v_i, s_j, v_j)``) is clipped to its positive eigen-part, so the whole matrix
    is positive semidefinite.  The indefinite part is concentrated: near a slow vehicle
    far from its conflict point the TTCP is very sensitive to speed, and one such pair
    can put an eigenvalue of -1e4 into the matrix; a uniform shift large enough to
    cover it would cripple the step in every other direction.
    """
    a2 = np.asarray(a, dtype=float).reshape(problem.n_vehicles, problem.horizon.steps)
    return hessian_matrix(problem, a2, convex)


def hessian_reference(problem: Problem, a: np.ndarray, convex: bool = False) -> np.ndarray:
    """:func:`hessian` in vectorised numpy: every sum over samples one matrix product
    against the tables of outer products (the compiled kernel's test oracle)."""
    p, h = problem.params, problem.horizon
    n, t = problem.n_vehicles, h.steps
    a = np.asarray(a, dtype=float).reshape(n, t)
    z, f = problem.n_zone_rows, problem.n_follow_rows
    tab = _tables(h)
    s_sub = problem.base_sub + a @ h.ms_sub.T
    v_end = problem.base_v + a @ h.mv_end.T
    two_rho = 2.0 * p.penalty
    w_v = two_rho * ((v_end > p.v_max_mps) + p.reverse_weight * (v_end < 0.0))
    diag = w_v @ tab.q_v + problem.self_hessian.reshape(n, t * t)
    hb = np.zeros((n, t, n, t))  # the (N*T, N*T) matrix itself, viewed by vehicle
    off_a: list[np.ndarray] = []  # off-diagonal blocks (a, b) += blk, scattered at the end
    off_b: list[np.ndarray] = []
    off_blk: list[np.ndarray] = []

    def off(ia: np.ndarray, ib: np.ndarray, blk: np.ndarray) -> None:
        off_a.extend((ia, ib))
        off_b.extend((ib, ia))
        off_blk.extend((blk, _transpose_blocks(blk, t)))

    if z or f:
        rows = s_sub[problem.rows_sub]
        coef = np.zeros_like(rows)  # per row and sub-sample: 2 rho (d r / d s)^2
        if z:
            m2, slope = zone_clearance(rows[: 2 * z] - problem.z_mid2, problem.z_half2)
            m_i, m_j = m2[:z], m2[z:]
            m, w_i, w_j = zone_depth(m_i, m_j)
            act = two_rho * (m > problem.z_slack_col)
            coef[:z] = act * (w_i * slope[:z]) ** 2
            coef[z : 2 * z] = act * (w_j * slope[z:]) ** 2
            off(problem.zi, problem.zj, (act * w_i * w_j * slope[:z] * slope[z:]) @ tab.q_sub)
        if f:
            delta, gate, dgate, lead_i = follow_window(
                problem,
                rows[2 * z : 2 * z + f] - problem.f_off_i_col,
                rows[2 * z + f :] - problem.f_off_j_col,
            )
            short = np.maximum(problem.f_gap_col - np.abs(delta), 0.0)
            act_f = gate * short > problem.f_slack_col
            sg = np.sign(delta) * (short > 0)
            d_lead = short * dgate
            r_i = act_f * (d_lead * lead_i - gate * sg)
            r_j = act_f * (gate * sg + d_lead * ~lead_i)
            coef[2 * z : 2 * z + f] = two_rho * r_i * r_i
            coef[2 * z + f :] = two_rho * r_j * r_j
            off(problem.fi, problem.fj, (two_rho * r_i * r_j) @ tab.q_sub)
        diag += (problem.inc_sub @ coef) @ tab.q_sub
        if z:
            ci_ss, ci_sv, ci_vv, cross = _ttcp_coefficients(problem, rows, v_end, convex)
            inc = problem.inc_zone  # (N, 2Z)
            diag += (inc @ ci_ss) @ tab.p_ss + (inc @ ci_sv) @ tab.p_sv_sym
            diag += (inc @ ci_vv) @ tab.q_v
            off(problem.zi, problem.zj, cross @ tab.cross)
    if off_a:
        blocks = np.concatenate(off_blk).reshape(-1, t, t)
        by_pair = hb.transpose(0, 2, 1, 3)  # (N, N, T, T) view: block (a, b) at [a, b]
        np.add.at(by_pair, (np.concatenate(off_a), np.concatenate(off_b)), blocks)
    idx = np.arange(n)
    hb[idx, :, idx, :] += diag.reshape(n, t, t)
    return hb.reshape(n * t, n * t)


def _transpose_blocks(blocks: np.ndarray, t: int) -> np.ndarray:
    return blocks.reshape(-1, t, t).transpose(0, 2, 1).reshape(-1, t * t)


def _ttcp_coefficients(
    problem: Problem, rows: np.ndarray, v_end: np.ndarray, convex: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Second derivatives of ``-w gamma^t r_g`` per zone row and step end.

    Returns, for the stacked [i; j] rows (2Z, T), the (s, s), (s, v) and (v, v)
    coefficients of each vehicle's own block, and (Z, 4T) coefficients of the (i, j)
    block in the order (s_i s_j, s_i v_j, v_i s_j, v_i v_j).
    """
    p, h = problem.params, problem.horizon
    ss, z = h.substeps, problem.n_zone_rows
    C, dl, wg, ve2 = p.ttcp_cap_s, p.abs_delta_s, p.pass_gate_m, p.v_eps_mps**2
    d = problem.z_cp2 - rows[: 2 * z, ss - 1 :: ss]  # (2Z, T), [i; j]
    v = v_end[problem.rows_sub[: 2 * z]]
    den2 = v * v + ve2
    den = np.sqrt(den2)
    den3 = den2 * den
    # T_k = d_k / den_k and its derivatives, signed so that x = T_i - T_j
    sgn = np.concatenate([np.ones((z, 1)), -np.ones((z, 1))])
    x_d = sgn / den
    x_v = -sgn * d * v / den3
    x_dv = -sgn * v / den3
    x_vv = -sgn * d * (ve2 - 2.0 * v * v) / (den3 * den2)
    tt = d / den
    x = tt[:z] - tt[z:]
    sa = np.sqrt(x * x + dl * dl)
    th = np.tanh((sa - dl) / C)
    phi1 = 1.0 - th * th
    psi = C * th - C
    y1 = x / sa
    psi1 = phi1 * y1
    psi2 = (-2.0 * th * phi1 / C) * y1 * y1 + phi1 * dl * dl / (sa * sa * sa)
    g = expit(d / wg)
    g1 = g * (1.0 - g) / wg
    g2 = g1 * (1.0 - 2.0 * g) / wg
    other = np.concatenate([g[z:], g[:z]])  # the partner's gate, stacked like g
    gg = g[:z] * g[z:]
    gg2 = np.concatenate([gg, gg])
    psi_2, psi1_2, psi2_2 = (np.concatenate([q, q]) for q in (psi, psi1, psi2))
    gu_d = g1 * other  # dG/dd_k; dG/dv_k = 0
    w = -np.concatenate([problem.w_pair_disc, problem.w_pair_disc])  # F = -S
    # own block of vehicle k (k = i rows, then j rows); d = cp - s flips the s sign once
    h_dd = gg2 * psi2_2 * x_d * x_d + psi_2 * g2 * other + 2.0 * psi1_2 * gu_d * x_d
    h_dv = gg2 * psi2_2 * x_d * x_v + gg2 * psi1_2 * x_dv + psi1_2 * gu_d * x_v
    h_vv = gg2 * psi2_2 * x_v * x_v + gg2 * psi1_2 * x_vv
    own_ss, own_sv, own_vv = w * h_dd, -w * h_dv, w * h_vv
    # cross block (i, j)
    xdi, xdj, xvi, xvj = x_d[:z], x_d[z:], x_v[:z], x_v[z:]
    gdi, gdj = gu_d[:z], gu_d[z:]
    c_dd = gg * psi2 * xdi * xdj + psi * g1[:z] * g1[z:] + psi1 * (gdi * xdj + gdj * xdi)
    c_dv = gg * psi2 * xdi * xvj + psi1 * gdi * xvj
    c_vd = gg * psi2 * xvi * xdj + psi1 * gdj * xvi
    c_vv = gg * psi2 * xvi * xvj
    wz = -problem.w_pair_disc
    x_ss, x_sv, x_vs, x_vv = wz * c_dd, -wz * c_dv, -wz * c_vd, wz * c_vv
    if convex:
        # per (row, step): the 4 x 4 matrix in (s_i, v_i, s_j, v_j), clipped to PSD
        m = np.empty((z, own_ss.shape[1], 4, 4))
        ii, jj = slice(None, z), slice(z, None)
        entries = {
            (0, 0): own_ss[ii], (0, 1): own_sv[ii], (1, 1): own_vv[ii],
            (2, 2): own_ss[jj], (2, 3): own_sv[jj], (3, 3): own_vv[jj],
            (0, 2): x_ss, (0, 3): x_sv, (1, 2): x_vs, (1, 3): x_vv,
        }  # fmt: skip
        for (r, c), val in entries.items():
            m[..., r, c] = m[..., c, r] = val
        lam, vec = np.linalg.eigh(m)
        m = np.einsum("...ab,...b,...cb->...ac", vec, np.maximum(lam, 0.0), vec)
        own_ss = np.concatenate([m[..., 0, 0], m[..., 2, 2]])
        own_sv = np.concatenate([m[..., 0, 1], m[..., 2, 3]])
        own_vv = np.concatenate([m[..., 1, 1], m[..., 3, 3]])
        x_ss, x_sv, x_vs, x_vv = m[..., 0, 2], m[..., 0, 3], m[..., 1, 2], m[..., 1, 3]
    cross = np.concatenate([x_ss, x_sv, x_vs, x_vv], axis=1)
    return own_ss, own_sv, own_vv, cross
