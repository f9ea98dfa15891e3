"""HDV preference estimation by the paper's back-propagation rule (Eq. 14 of DESIGN.md).

Differentiating the reward gap between the APG's estimated action ``a_hat`` and the
observed action ``a_obs`` with respect to the weights gives, per self-reward component
``k`` (features ``f = [a, -d_o, -a^2]``) and for the group weight:

    alpha_k <- alpha_k - mu * (f_k(a_hat) - f_k(a_obs))
    beta    <- beta    - mu * (sum_j r_g(a_hat) - sum_j r_g(a_obs))

with ``mu = 1``.  One observation spans one tick (0.1 s), so the raw feature differences
are tiny and of very different sizes; each is scaled by ``scale`` so that a deviation
sustained for about one second moves the weight by about half its initial value, and
the weights are clipped to ``[initial / 4, initial * 4]``.

Consequences the tests check: a driver more aggressive than estimated (accelerating
harder, making more progress) drifts to larger alpha_1 and alpha_2; a more cautious one
that opens the time gap at its conflict point (TTCP) drifts to larger beta.  The beta
rule reads the pair's TTCP gap, so braking raises beta when it widens the gap (the
driver arrives second) and lowers it when it narrows it (the driver was ahead): that is
the paper's rule, stated rather than papered over.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.problem import Problem
from solver.utility import ttcp_reward

__all__ = ["PreferenceConfig", "observed_features", "update_preferences"]


@dataclass(frozen=True)
class PreferenceConfig:
    """Learning rate, feature scales and clipping of the estimates."""

    mu: float = 1.0
    alpha0: tuple[float, float, float] = (2.0, 1.0, 0.05)
    beta0: float = 10.0
    # per unit of feature difference over one 0.1 s observation:
    # alpha_1 per m/s^2, alpha_2 per m of progress, alpha_3 per (m/s^2)^2, beta per s of TTCP
    scale: tuple[float, float, float, float] = (0.05, 5.0, 6.25e-4, 8.0)
    clip_factor: float = 4.0

    def __post_init__(self) -> None:
        if self.mu <= 0 or self.clip_factor < 1 or self.beta0 <= 0 or min(self.alpha0) <= 0:
            raise ValueError("invalid preference configuration")

    @property
    def alpha_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        a0 = np.asarray(self.alpha0)
        return a0 / self.clip_factor, a0 * self.clip_factor

    @property
    def beta_bounds(self) -> tuple[float, float]:
        return self.beta0 / self.clip_factor, self.beta0 * self.clip_factor


def observed_features(
    problem: Problem, idx: np.ndarray, a_act: np.ndarray, dt_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Features of vehicles ``idx`` over one observation of ``dt_s`` [s] from the state of
    ``problem`` (the previous tick), when every vehicle applies ``a_act`` (N,) [m/s^2].

    Returns self features (len(idx), 3) = [a, -d_o, -a^2] and the group reward
    sum_j r_g (len(idx),) over the previous tick's conflict pairs.
    """
    s = problem.s0 + problem.v0 * dt_s + 0.5 * a_act * dt_s**2
    v = np.maximum(problem.v0 + a_act * dt_s, 0.0)
    a_i = a_act[idx]
    feats = np.stack([a_i, s[idx] - problem.length_m[idx], -(a_i**2)], axis=1)
    r = ttcp_reward(
        problem.z_cp_i - s[problem.zi],
        v[problem.zi],
        problem.z_cp_j - s[problem.zj],
        v[problem.zj],
        problem.params,
    )
    per_vehicle = np.bincount(problem.zi, r, problem.n_vehicles) + np.bincount(
        problem.zj, r, problem.n_vehicles
    )
    return feats, per_vehicle[idx]


def update_preferences(
    alpha: np.ndarray,
    beta: np.ndarray,
    f_hat: np.ndarray,
    f_obs: np.ndarray,
    g_hat: np.ndarray,
    g_obs: np.ndarray,
    config: PreferenceConfig | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One step of Eq. 14 for K HDVs: alpha (K, 3), beta (K,), features as above."""
    cfg = config or PreferenceConfig()
    scale = np.asarray(cfg.scale)
    lo, hi = cfg.alpha_bounds
    alpha_new = alpha - cfg.mu * scale[:3] * (f_hat - f_obs)
    beta_new = beta - cfg.mu * scale[3] * (g_hat - g_obs)
    blo, bhi = cfg.beta_bounds
    return np.clip(alpha_new, lo, hi), np.clip(beta_new, blo, bhi)
