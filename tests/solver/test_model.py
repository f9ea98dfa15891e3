"""Kinematics: the affine rollout equals a step-by-step integration."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from solver.model import Horizon, free_flow_plan, reach_m, rollout, shift_plan

H = Horizon()


def integrate(s0: float, v0: float, a: np.ndarray, dt: float, sub: int) -> tuple[list, list]:
    """Explicit integration with a fine step: exact for piecewise-constant a."""
    s, v, ss, vs = s0, v0, [], []
    h = dt / sub
    for a_t in a:
        for _ in range(sub):
            s += v * h + 0.5 * a_t * h * h
            v += a_t * h
            ss.append(s)
        vs.append(v)
    return ss, vs


@given(
    st.floats(0, 150),
    st.floats(0, 12),
    st.lists(st.floats(-4, 2), min_size=8, max_size=8),
)
def test_rollout_matches_step_by_step_integration(s0: float, v0: float, a: list) -> None:
    acc = np.array([a])
    ro = rollout(np.array([s0]), np.array([v0]), acc, H)
    ss, vs = integrate(s0, v0, acc[0], H.dt_s, H.substeps)
    np.testing.assert_allclose(ro.s_sub[0], ss, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(ro.v_end[0], vs, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(ro.s_end[0], ss[H.substeps - 1 :: H.substeps], atol=1e-9)


@given(st.lists(st.floats(0, 14), min_size=1, max_size=6))
def test_free_flow_plan_respects_bounds_and_lands_on_v_max(v0: list) -> None:
    v = np.array(v0)
    a = free_flow_plan(v, H, 2.0, 10.0)
    assert np.all(a <= 2.0 + 1e-12) and np.all(a >= -2.0 - 1e-12)
    v_end = rollout(np.zeros_like(v), v, a, H).v_end
    expect = np.where(v <= 10.0, np.minimum(10.0, v + 8.0), np.maximum(10.0, v - 8.0))
    np.testing.assert_allclose(v_end[:, -1], expect, atol=1e-9)  # 2 m/s^2 for 4 s
    assert np.all(v_end <= np.maximum(v, 10.0)[:, None] + 1e-9)
    assert np.all(reach_m(v, H, 2.0, 10.0) >= v * H.duration_s - 1e-9)


def test_shift_plan_averages_over_the_new_window() -> None:
    a = np.array([[1.0, -1.0, 0.5, 0.5, 0.0, 0.0, 2.0, -4.0]])
    shifted = shift_plan(a, 0.1, H)
    assert shifted[0, 0] == 0.8 * 1.0 + 0.2 * -1.0
    assert shifted[0, -1] == -4.0
    np.testing.assert_array_equal(shift_plan(a, 0.0, H), a)


def test_horizon_rejects_nonsense() -> None:
    import pytest

    with pytest.raises(ValueError):
        Horizon(dt_s=0.0)
    with pytest.raises(ValueError):
        Horizon(gamma=1.5)
