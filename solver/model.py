"""Vehicle kinematics over the planning horizon, affine in the accelerations.

Each vehicle moves along its path by arc length ``s`` [m] with speed ``v`` [m/s].
Accelerations ``a[i, t]`` [m/s^2] are piecewise constant over ``steps`` plan steps of
``dt_s`` seconds.  Positions and speeds at any time are then affine in ``a``:

    s(tau) = s0 + v0 * tau + a @ Ms(tau).T,      v(tau) = v0 + a @ Mv(tau).T

with constant matrices precomputed once per horizon.  Rollouts and their Jacobians are
exact and cost one matrix product.  Collision terms are evaluated on a sub-grid of
``substeps`` samples per plan step (0.1 s by default) so that no vehicle can jump over a
conflict zone between two samples (DESIGN.md section 2).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Horizon", "Rollout", "free_flow_plan", "reach_m", "rollout", "shift_plan"]


def _position_matrix(tau: np.ndarray, dt_s: float, steps: int) -> np.ndarray:
    """d s(tau) / d a_t for piecewise-constant accelerations [s^2], shape (len(tau), steps)."""
    start = np.arange(steps) * dt_s
    inside = np.clip(tau[:, None] - start[None, :], 0.0, dt_s)  # time spent under a_t so far
    after = np.clip(tau[:, None] - start[None, :] - dt_s, 0.0, None)  # time since a_t ended
    return 0.5 * inside**2 + inside * after


def _speed_matrix(tau: np.ndarray, dt_s: float, steps: int) -> np.ndarray:
    """d v(tau) / d a_t [s], shape (len(tau), steps)."""
    start = np.arange(steps) * dt_s
    return np.clip(tau[:, None] - start[None, :], 0.0, dt_s)


@dataclass(frozen=True)
class Horizon:
    """The planning horizon: ``steps`` plan steps of ``dt_s`` [s], discount ``gamma``.

    ``substeps`` collision samples per plan step; the last sample of each step is the
    step's end, so step-end quantities are a strided view of the sub-grid.
    """

    dt_s: float = 0.5
    steps: int = 8
    substeps: int = 5
    gamma: float = 0.9
    tau_sub: np.ndarray = field(init=False, repr=False, compare=False)
    ms_sub: np.ndarray = field(init=False, repr=False, compare=False)
    ms_end: np.ndarray = field(init=False, repr=False, compare=False)
    mv_end: np.ndarray = field(init=False, repr=False, compare=False)
    discount: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (self.dt_s > 0 and self.steps >= 1 and self.substeps >= 1):
            raise ValueError(f"invalid horizon: dt_s={self.dt_s}, steps={self.steps}")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma must lie in (0, 1], got {self.gamma}")
        k = self.steps * self.substeps
        tau_sub = (np.arange(k) + 1) * (self.dt_s / self.substeps)
        tau_end = (np.arange(self.steps) + 1) * self.dt_s
        for name, value in (
            ("tau_sub", tau_sub),
            ("ms_sub", _position_matrix(tau_sub, self.dt_s, self.steps)),
            ("ms_end", _position_matrix(tau_end, self.dt_s, self.steps)),
            ("mv_end", _speed_matrix(tau_end, self.dt_s, self.steps)),
            ("discount", self.gamma ** np.arange(self.steps)),
        ):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def duration_s(self) -> float:
        """Look-ahead [s]."""
        return self.dt_s * self.steps

    @property
    def tau_end(self) -> np.ndarray:
        """Step-end times [s], shape (steps,)."""
        return self.tau_sub[self.substeps - 1 :: self.substeps]


@dataclass(frozen=True)
class Rollout:
    """Positions on the sub-grid and positions/speeds at step ends, each (N, ...)."""

    s_sub: np.ndarray  # [m], (N, steps * substeps)
    s_end: np.ndarray  # [m], (N, steps)
    v_end: np.ndarray  # [m/s], (N, steps)


def rollout(s0: np.ndarray, v0: np.ndarray, a: np.ndarray, horizon: Horizon) -> Rollout:
    """Exact rollout of piecewise-constant accelerations ``a`` (N, steps) from (s0, v0)."""
    s0 = np.asarray(s0, dtype=float)[:, None]
    v0 = np.asarray(v0, dtype=float)[:, None]
    s_sub = s0 + v0 * horizon.tau_sub + a @ horizon.ms_sub.T
    v_end = v0 + a @ horizon.mv_end.T
    return Rollout(
        s_sub=s_sub, s_end=s_sub[:, horizon.substeps - 1 :: horizon.substeps], v_end=v_end
    )


def free_flow_plan(
    v0: np.ndarray, horizon: Horizon, a_max: float, v_max: np.ndarray | float
) -> np.ndarray:
    """Accelerate at ``a_max`` until ``v_max``, then hold: the plan of an unhindered vehicle.

    Vectorised over vehicles; the step that reaches ``v_max`` uses the exact acceleration
    that lands on it, so the speed never overshoots.  Vehicles above ``v_max`` slow down
    at ``a_max`` magnitude toward it.
    """
    v0 = np.asarray(v0, dtype=float)
    v_max_arr = np.broadcast_to(np.asarray(v_max, dtype=float), v0.shape)
    t_end = horizon.tau_end  # (T,)
    dt = horizon.dt_s
    v_target = v_max_arr[:, None]
    # speed at step ends under max acceleration toward the target, clipped at the target
    up = np.minimum(v0[:, None] + a_max * t_end, v_target)
    down = np.maximum(v0[:, None] - a_max * t_end, v_target)
    v_end = np.where(v0[:, None] <= v_target, up, down)
    v_start = np.concatenate([v0[:, None], v_end[:, :-1]], axis=1)
    return (v_end - v_start) / dt


def reach_m(v0: np.ndarray, horizon: Horizon, a_max: float, v_max: float) -> np.ndarray:
    """Largest distance [m] each vehicle can cover within the horizon (for pruning)."""
    a = free_flow_plan(v0, horizon, a_max, max(v_max, float(np.max(v0, initial=0.0))))
    return np.asarray(a @ horizon.ms_end[-1] + np.asarray(v0) * horizon.duration_s)


def shift_plan(a: np.ndarray, shift_s: float, horizon: Horizon) -> np.ndarray:
    """The plan ``a`` (N, steps) advanced by ``shift_s`` [s]: the warm start of the next tick.

    Each new step averages the old piecewise-constant acceleration over its new time
    window; the last step repeats the old last step.
    """
    if a.size == 0 or shift_s <= 0:
        return a.copy()
    dt = horizon.dt_s
    whole, frac = divmod(shift_s, dt)
    k = int(whole)
    w = frac / dt
    idx = np.minimum(np.arange(horizon.steps) + k, horizon.steps - 1)
    nxt = np.minimum(idx + 1, horizon.steps - 1)
    return np.asarray((1.0 - w) * a[:, idx] + w * a[:, nxt])
