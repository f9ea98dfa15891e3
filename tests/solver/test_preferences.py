"""HDV preference estimation (Eq. 14) against synthetic drivers that deviate from the
APG's estimate in a known direction."""

from __future__ import annotations

import numpy as np
import pytest

from solver.apg import APGPlanner
from solver.geometry import default_map
from solver.planning import Plan, VehicleSnapshot
from solver.preferences import PreferenceConfig, update_preferences

MAP = default_map()


def drive(offset_mps2: float, hdv_start_m: float, ticks: int = 20) -> Plan:
    """One HDV (S->N) crossing one CAV (E->W); the HDV applies the APG's estimate of its
    action plus ``offset`` each 0.1 s tick, the CAV its command."""
    pl = APGPlanner(MAP)
    paths = [MAP.route_index("S", "N"), MAP.route_index("E", "W")]
    box = MAP.paths[paths[0]].box_entry_s
    s = np.array([box - hdv_start_m, box - 25.0])
    v = np.array([8.0, 8.0])
    a = np.array([np.nan, np.nan])
    plan = None
    for k in range(ticks):
        vehicles = [
            VehicleSnapshot("h", "hdv", paths[0], s[0], v[0], a[0]),
            VehicleSnapshot("c", "cav", paths[1], s[1], v[1], a[1]),
        ]
        plan = pl.plan(vehicles, 0.1 * k)
        a = plan.first_accel.copy()
        a[0] = float(np.clip(a[0] + offset_mps2, -4.0, 2.0))
        a = np.where(v + 0.1 * a < 0, -v / 0.1, a)
        s = s + 0.1 * v + 0.005 * a
        v = v + 0.1 * a
    assert plan is not None
    return plan


def test_a_driver_more_aggressive_than_estimated_drifts_to_larger_alpha() -> None:
    plan = drive(+1.5, hdv_start_m=30.0)
    alpha0 = np.array(PreferenceConfig().alpha0)
    assert plan.alpha[0, 0] > alpha0[0] and plan.alpha[0, 1] > alpha0[1]
    np.testing.assert_array_equal(plan.alpha[1], alpha0)  # the CAV is not estimated


def test_a_driver_more_cautious_than_estimated_drifts_to_larger_beta() -> None:
    """The HDV arrives second; braking more than estimated widens the TTCP gap."""
    plan = drive(-1.5, hdv_start_m=32.0)
    assert plan.beta[0] > PreferenceConfig().beta0
    assert plan.alpha[0, 0] < PreferenceConfig().alpha0[0]


def test_update_rule_signs_and_clipping() -> None:
    cfg = PreferenceConfig()
    alpha = np.array([[2.0, 1.0, 0.05]])
    beta = np.array([10.0])
    f_hat = np.array([[0.0, -100.0, 0.0]])
    f_obs = np.array([[1.0, -99.9, -1.0]])  # harder, further, less comfort-minded
    a_new, b_new = update_preferences(alpha, beta, f_hat, f_obs, np.ones(1), 3 * np.ones(1))
    assert a_new[0, 0] > 2.0 and a_new[0, 1] > 1.0 and a_new[0, 2] < 0.05
    assert b_new[0] > 10.0
    huge = update_preferences(alpha, beta, f_hat, f_obs + 1e6, np.ones(1), 1e6 * np.ones(1))
    lo, hi = cfg.alpha_bounds
    assert (
        np.all(huge[0] >= lo)
        and np.all(huge[0] <= hi)
        and huge[1][0] == pytest.approx(cfg.beta_bounds[1])
    )
    with pytest.raises(ValueError):
        PreferenceConfig(mu=0.0)
