"""Rewards, individual utility, the potential and the constraint residuals, with gradients.

Everything is a function of the accelerations ``a`` (N, T) of one :class:`Problem`.

* Self reward (Eq. 3, weighted as in Eq. 14): per step
  ``r_s = w1*a - w2*d_o - w3*a^2 - wj*(a_t - a_{t-1})^2`` with ``d_o`` the distance left
  to the path's end at the step's end.  The paper writes ``j^2`` but defines it as the
  square of acceleration (w3); the change-of-acceleration term (wj, first step against
  the last command) is this project's addition against bang-bang jitter.
* Group reward (Eq. 3), per conflict pair and step: ``|TTCP_i - TTCP_j|`` with
  ``TTCP = d_cp / sqrt(v^2 + v_eps^2)``, a smooth ``|.|``, a soft cap ``C tanh(x / C)``,
  and the pair scoring the cap ``C`` once either vehicle has passed the point (through
  ``sigmoid(d_cp / 0.5 m)``): scoring a passed pair zero punishes passing and deadlocks.
* Potential (Eq. 13): ``S = sum_t gamma^t (sum_i r_s,i + sum_pairs w_ij r_g,ij)``.  With
  phi = 1 and equal alpha, beta it is an exact potential of the individual utilities
  (Eq. 2 / Eq. 14): a unilateral change of ``a_i`` changes ``u_i`` and ``S`` equally.
  With per-vehicle beta and the (beta_i + beta_j)/2 pair weight it is only a weighted
  approximation — we do not claim exactness there.
* Constraints (Eq. 15) as residuals [m or m/s]: no co-occupancy of a conflict zone on
  the 0.1 s sub-grid (``relu(min of four signed clearances)``), the following gap in a
  shared lane, and ``0 <= v <= v_max`` at step ends.  Each row's residual is measured
  beyond the slack it starts with.  The penalty is ``penalty * sum(residual^2)``, a
  speed below zero weighted ``reverse_weight`` times more (it cannot be driven).

The solver minimises ``F = -S + penalty``; :func:`objective` returns ``F`` and its exact
gradient in one pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import expit

from solver.kernels import objective_and_gradient
from solver.problem import Params, Problem, zone_clearance, zone_depth

__all__ = [
    "Evaluation",
    "constraint_jacobian",
    "evaluate",
    "individual_utility",
    "max_violation",
    "objective",
    "pair_group_rewards",
    "potential",
    "potential_terms",
    "ttcp_reward",
]


def ttcp_reward(
    d_i: np.ndarray, v_i: np.ndarray, d_j: np.ndarray, v_j: np.ndarray, params: Params
) -> np.ndarray:
    """Group reward r_g (Eq. 3, regularised) of a pair from distances to its conflict
    point [m] and speeds [m/s]; elementwise.  A passed pair scores the cap."""
    p = params
    t_i = d_i / np.sqrt(v_i * v_i + p.v_eps_mps**2)
    t_j = d_j / np.sqrt(v_j * v_j + p.v_eps_mps**2)
    gap = np.sqrt((t_i - t_j) ** 2 + p.abs_delta_s**2) - p.abs_delta_s
    capped = p.ttcp_cap_s * np.tanh(gap / p.ttcp_cap_s)
    gate = expit(d_i / p.pass_gate_m) * expit(d_j / p.pass_gate_m)
    return np.asarray(p.ttcp_cap_s + gate * (capped - p.ttcp_cap_s))


def pair_group_rewards(problem: Problem, a: np.ndarray) -> np.ndarray:
    """Discounted group reward sum_t gamma^t r_g per zone row (Z,), unweighted."""
    h = problem.horizon
    a = np.asarray(a, dtype=float).reshape(problem.n_vehicles, h.steps)
    s_end = (problem.base_sub + a @ h.ms_sub.T)[:, h.substeps - 1 :: h.substeps]
    v_end = problem.base_v + a @ h.mv_end.T
    r = ttcp_reward(
        problem.z_cp_i[:, None] - s_end[problem.zi],
        v_end[problem.zi],
        problem.z_cp_j[:, None] - s_end[problem.zj],
        v_end[problem.zj],
        problem.params,
    )
    return np.asarray(r @ h.discount)


@dataclass(frozen=True)
class Evaluation:
    """One evaluation: the potential's named terms, the penalty, and residual maxima."""

    terms: dict[str, float]
    potential: float
    penalty: float
    objective: float
    max_violation: float
    grad: np.ndarray | None


def evaluate(
    problem: Problem, a: np.ndarray, grad: bool = True, constraints: bool = True
) -> Evaluation:
    """Evaluate every term at ``a`` (N, T); with ``grad`` also d objective / d a.

    With ``constraints=False`` the objective and gradient are those of ``-S`` alone (the
    form SLSQP uses, with the constraints passed separately); the penalty and the
    residual maximum are still reported.
    """
    a = np.asarray(a, dtype=float).reshape(problem.n_vehicles, problem.horizon.steps)
    stats = np.empty(4)
    obj, g = objective_and_gradient(problem, a, constraints, stats)
    pot, pen, maxv, ttcp = (float(v) for v in stats)
    pen *= problem.params.penalty

    h = problem.horizon
    s_end = problem.base_sub[:, h.substeps - 1 :: h.substeps] + a @ h.ms_end.T
    da = a @ _DIFF[h.steps].T - problem.a_prev_col
    terms = {
        "acceleration": float(np.vdot(problem.w_self[:, 0:1] * h.discount, a)),
        "progress": float(
            -np.vdot(problem.w_self[:, 1:2] * h.discount, problem.length_m[:, None] - s_end)
        ),
        "comfort": float(-np.vdot(problem.w3_disc, a * a)),
        "smoothness": float(-np.vdot(problem.wj_disc, da * da)),
        "ttcp": ttcp,
    }
    return Evaluation(terms, pot, pen, obj, maxv, g if grad else None)


class _DiffCache(dict[int, np.ndarray]):
    def __missing__(self, t: int) -> np.ndarray:
        d = np.eye(t) - np.eye(t, k=-1)
        d.setflags(write=False)
        self[t] = d
        return d


_DIFF = _DiffCache()  # first-difference matrices: da = a @ D.T - [a_prev, 0, ...]


def _core(
    problem: Problem, a: np.ndarray, want_grad: bool, constraints: bool, want_max: bool = False
) -> tuple[float, np.ndarray | None, float, float, float, float]:
    """The hot path: (objective, gradient, potential, penalty, max residual, ttcp term).

    Vectorised over vehicles, pair rows and sub-samples; each line is one or two numpy
    operations on small arrays, so the cost is their count: pair kinds absent from the
    problem are skipped.  The max residual is computed only ``want_max`` (else -1).
    """
    p, h = problem.params, problem.horizon
    z, f = problem.n_zone_rows, problem.n_follow_rows
    rho = p.penalty if constraints else 0.0
    s_sub = problem.base_sub + a @ h.ms_sub.T
    v_end = problem.base_v + a @ h.mv_end.T
    dmat = _DIFF[h.steps]
    da = a @ dmat.T - problem.a_prev_col
    wjda = problem.wj_disc * da
    w3a = problem.w3_disc * a
    pot = problem.self_const + float(np.vdot(problem.lin_self, a) - np.vdot(w3a, a))
    pot -= float(np.vdot(wjda, da))
    over = np.maximum(v_end - p.v_max_mps, 0.0)
    under = np.maximum(-v_end, 0.0)
    kr = p.reverse_weight
    pen = float(np.vdot(over, over) + kr * np.vdot(under, under))
    maxv = max(float(over.max(initial=0.0)), float(under.max(initial=0.0))) if want_max else -1.0
    g_v = 2.0 * rho * (over - kr * under) if want_grad else None
    ttcp = 0.0
    g_rows = None
    if z or f:
        rows = s_sub[problem.rows_sub]
        g_rows = np.empty_like(rows) if want_grad else None
        if z:
            zpen, zmax, ttcp, gv2 = _zone_terms(problem, rows, v_end, g_rows, rho, want_max)
            pen += zpen
            maxv = max(maxv, zmax)
            if g_v is not None and gv2 is not None:
                g_v += problem.inc_zone @ gv2
        if f:
            fpen, fmax = _follow_terms(problem, rows, g_rows, rho, want_max)
            pen += fpen
            maxv = max(maxv, fmax)
    pot += ttcp
    pen *= p.penalty
    obj = -pot + (pen if constraints else 0.0)
    if not want_grad:
        return obj, None, pot, pen, maxv, ttcp
    g_a = -problem.lin_self + 2.0 * w3a + 2.0 * (wjda @ dmat) + g_v @ h.mv_end
    if g_rows is not None:
        g_a += (problem.inc_sub @ g_rows) @ h.ms_sub
    return obj, g_a, pot, pen, maxv, ttcp


def _zone_terms(
    problem: Problem,
    rows: np.ndarray,
    v_end: np.ndarray,
    g_rows: np.ndarray | None,
    rho: float,
    want_max: bool,
) -> tuple[float, float, float, np.ndarray | None]:
    """Zone rows: co-occupancy residuals and the group reward; writes d F / d s of the
    rows ``[:2Z]`` into ``g_rows``.  Returns (sum of squared residuals, max residual,
    ttcp term of S, d F / d v at step ends for the stacked [i; j] rows)."""
    p = problem.params
    ss, z = problem.horizon.substeps, problem.n_zone_rows
    # clearance to the nearer end of the zone on each path; co-occupied when both > 0
    m2, slope = zone_clearance(rows[: 2 * z] - problem.z_mid2, problem.z_half2)
    m_i, m_j = m2[:z], m2[z:]
    m, w_i, w_j = zone_depth(m_i, m_j)
    zres = np.maximum(m - problem.z_slack_col, 0.0)
    sq = float(np.vdot(zres, zres))
    zmax = float(zres.max()) if want_max else -1.0
    # group reward at step ends (Eq. 3, regularised), rows [i; j] stacked
    C = p.ttcp_cap_s
    d2 = problem.z_cp2 - rows[: 2 * z, ss - 1 :: ss]
    v2 = v_end[problem.rows_sub[: 2 * z]]
    den2 = np.sqrt(v2 * v2 + p.v_eps_mps**2)
    t2 = d2 / den2
    x = t2[:z] - t2[z:]
    sa = np.sqrt(x * x + p.abs_delta_s**2)
    th = np.tanh((sa - p.abs_delta_s) * (1.0 / C))
    g2 = expit(d2 * (1.0 / p.pass_gate_m))
    gg = g2[:z] * g2[z:]
    capm = C * th - C
    wt = problem.w_pair_disc
    ttcp = float(np.vdot(wt, gg * capm)) + problem.ttcp_const
    if g_rows is None:
        return sq, zmax, ttcp, None
    # co-occupancy: the (soft) argmin clearance carries the gradient
    gz = 2.0 * rho * zres
    g_rows[: 2 * z] = slope * np.concatenate([gz * w_i, gz * w_j])
    # group reward: d(-w r_g)/d(s, v) through the TTCP gap and through the passed gates
    dr_dx = wt * gg * (1.0 - th * th) * (x / sa)
    dx2 = np.concatenate([dr_dx, -dr_dx]) / den2
    wcap = wt * capm
    dgate = np.concatenate([g2[z:] * wcap, g2[:z] * wcap]) * g2 * (1.0 - g2)
    g_rows[: 2 * z, ss - 1 :: ss] += dx2 + dgate * (1.0 / p.pass_gate_m)
    return sq, zmax, ttcp, dx2 * (d2 * v2 / (den2 * den2))


def follow_window(
    problem: Problem, ci: np.ndarray, cj: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Shared-coordinate geometry of follow rows: ``delta = c_i - c_j``, the soft window
    gate on the leader's coordinate, its slope d gate / d c_leader, and whether i leads."""
    lead = np.maximum(ci, cj)
    e1 = expit((lead - problem.f_lo_col) * problem.inv_gate)
    e2 = expit((problem.f_hi_col - lead) * problem.inv_gate)
    gate = e1 * e2
    return ci - cj, gate, gate * (e2 - e1) * problem.inv_gate, ci >= cj


def _follow_terms(
    problem: Problem, rows: np.ndarray, g_rows: np.ndarray | None, rho: float, want_max: bool
) -> tuple[float, float]:
    """Follow rows: gap residuals in the shared coordinate while the leader is inside
    the window; writes d F / d s of the rows ``[2Z:]`` into ``g_rows``."""
    z, f = problem.n_zone_rows, problem.n_follow_rows
    ci = rows[2 * z : 2 * z + f] - problem.f_off_i_col
    cj = rows[2 * z + f :] - problem.f_off_j_col
    delta, gate, dgate, lead_i = follow_window(problem, ci, cj)
    short = np.maximum(problem.f_gap_col - np.abs(delta), 0.0)
    fres = np.maximum(gate * short - problem.f_slack_col, 0.0)
    sq = float(np.vdot(fres, fres))
    fmax = float(fres.max()) if want_max else -1.0
    if g_rows is not None:
        gf = 2.0 * rho * fres
        g_gap = gf * gate * (short > 0) * np.sign(delta)
        g_lead = gf * short * dgate
        g_rows[2 * z : 2 * z + f] = g_lead * lead_i - g_gap
        g_rows[2 * z + f :] = g_gap + g_lead * ~lead_i
    return sq, fmax


def objective(
    problem: Problem, a: np.ndarray, constraints: bool = True
) -> tuple[float, np.ndarray]:
    """``F = -S + penalty`` (or ``-S`` alone) and its gradient, shaped like ``a``: the
    solvers' hot path, compiled (``solver.kernels``; :func:`_core` is its reference)."""
    a2 = np.asarray(a, dtype=float).reshape(problem.n_vehicles, problem.horizon.steps)
    obj, g = objective_and_gradient(problem, a2, constraints)
    return obj, g.reshape(np.shape(a))


def potential(problem: Problem, a: np.ndarray) -> float:
    """The potential S (Eq. 13), maximised by the plan."""
    return evaluate(problem, a, grad=False).potential


def potential_terms(problem: Problem, a: np.ndarray) -> dict[str, float]:
    """S split into its named terms (they sum to S), for explaining a plan."""
    return evaluate(problem, a, grad=False).terms


def max_violation(problem: Problem, a: np.ndarray) -> float:
    """Largest constraint residual [m or m/s] beyond the rows' initial slack."""
    return evaluate(problem, a, grad=False).max_violation


def individual_utility(problem: Problem, a: np.ndarray, i: int) -> float:
    """u_i of Eq. 14: vehicle i's self reward plus its own weight on every pair it is in.

    Computed independently of :func:`potential` (own loop over i's pairs, weights alpha_i
    and beta_i without phi), so the exact-potential identity is a real check: with
    phi = 1 and one alpha and beta for all, u_i and S change equally under any unilateral
    change of a_i.
    """
    p, h = problem.params, problem.horizon
    a = np.asarray(a, dtype=float).reshape(problem.n_vehicles, h.steps)
    s_sub = problem.base_sub[i] + a[i] @ h.ms_sub.T
    s_end = s_sub[h.substeps - 1 :: h.substeps]
    v_end = problem.base_v[i] + a[i] @ h.mv_end.T
    w1, w2, w3 = problem.alpha[i]
    da = np.diff(a[i], prepend=problem.a_prev[i])
    r_s = w1 * a[i] - w2 * (problem.length_m[i] - s_end) - w3 * a[i] ** 2
    r_s = r_s - p.jerk_weight * da**2
    u = float(r_s @ h.discount)
    for r in range(problem.n_zone_rows):
        zi, zj = int(problem.zi[r]), int(problem.zj[r])
        if i not in (zi, zj):
            continue
        me, other = (zi, zj) if i == zi else (zj, zi)
        cp_me = problem.z_cp_i[r] if i == zi else problem.z_cp_j[r]
        cp_ot = problem.z_cp_j[r] if i == zi else problem.z_cp_i[r]
        s_o = problem.base_sub[other] + a[other] @ h.ms_sub.T
        s_o_end = s_o[h.substeps - 1 :: h.substeps]
        v_o = problem.base_v[other] + a[other] @ h.mv_end.T
        r_g = ttcp_reward(cp_me - s_end, v_end, cp_ot - s_o_end, v_o, p)
        u += float(problem.beta[me] * (r_g @ h.discount))
    return u


def constraint_jacobian(problem: Problem, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hard-constraint form for SLSQP: values ``c(a) >= 0`` and their Jacobian (m, N*T).

    The same rows as the penalty: per zone row and sub-sample ``slack - depth``,
    per follow row and sub-sample ``slack - gate * (gap_min - gap)``, per vehicle and step
    ``v_max - v`` and ``v``.
    """
    p, h = problem.params, problem.horizon
    n, t = problem.n_vehicles, h.steps
    a = np.asarray(a, dtype=float).reshape(n, t)
    s_sub = problem.base_sub + a @ h.ms_sub.T
    v_end = problem.base_v + a @ h.mv_end.T
    k = s_sub.shape[1]
    z, f = problem.n_zone_rows, problem.n_follow_rows
    blocks: list[np.ndarray] = []
    jacs: list[np.ndarray] = []
    ms = h.ms_sub  # (K, T)
    if z:
        m2, slope = zone_clearance(
            s_sub[problem.rows_sub[: 2 * z]] - problem.z_mid2, problem.z_half2
        )
        m, w_i, w_j = zone_depth(m2[:z], m2[z:])
        blocks.append((problem.z_slack_col - m).ravel())
        jac = np.zeros((z, k, n, t))
        zr = np.arange(z)
        jac[zr, :, problem.zi, :] -= (w_i * slope[:z])[:, :, None] * ms[None, :, :]
        jac[zr, :, problem.zj, :] -= (w_j * slope[z:])[:, :, None] * ms[None, :, :]
        jacs.append(jac.reshape(z * k, n * t))
    if f:
        delta, gate, dgate, lead_i = follow_window(
            problem,
            s_sub[problem.fi] - problem.f_off_i_col,
            s_sub[problem.fj] - problem.f_off_j_col,
        )
        margin = problem.f_gap_col - np.abs(delta)
        blocks.append((problem.f_slack_col - gate * margin).ravel())
        sg = np.sign(delta)
        d_lead = margin * dgate
        jac = np.zeros((f, k, n, t))
        fr = np.arange(f)
        jac[fr, :, problem.fi, :] -= (d_lead * lead_i - gate * sg)[:, :, None] * ms[None, :, :]
        jac[fr, :, problem.fj, :] -= (gate * sg + d_lead * ~lead_i)[:, :, None] * ms[None, :, :]
        jacs.append(jac.reshape(f * k, n * t))
    eye = np.eye(n)
    mv = np.einsum("ni,tj->ntij", eye, h.mv_end).reshape(n * t, n * t)
    blocks += [(p.v_max_mps - v_end).ravel(), v_end.ravel()]
    jacs += [-mv, mv]
    return np.concatenate(blocks), np.concatenate(jacs, axis=0)
