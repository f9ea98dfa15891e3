"""Temporal safety constraints: occupancy intervals that do not overlap, orders that are
kept, HDVs yielded to (what every baseline keeps is in ``test_baselines.py``)."""

from __future__ import annotations

import numpy as np

from solver.baselines.tsc import TscParams, TscPlanner
from solver.geometry import default_map
from solver.model import Horizon, rollout
from solver.planning import VehicleSnapshot

MAP = default_map()
SN = MAP.route_index("S", "N")
WE = MAP.route_index("W", "E")
ZONE = int(MAP.conflicts.zones_for(SN, WE)[0])  # the one zone S->N and W->E share
SN_IN, SN_OUT = float(MAP.conflicts.zone_a_in[ZONE]), float(MAP.conflicts.zone_a_out[ZONE])
WE_IN, WE_OUT = float(MAP.conflicts.zone_b_in[ZONE]), float(MAP.conflicts.zone_b_out[ZONE])


def interval(
    s0: float, s_sub: np.ndarray, x_in: float, x_out: float, h: Horizon
) -> tuple[float, float]:
    """When a rollout from ``s0`` (``s_sub`` on the sub-grid) reaches ``x_in`` and
    ``x_out`` [s], interpolated between samples (inf: not within the horizon)."""
    times = np.concatenate([[0.0], h.tau_sub])
    s = np.concatenate([[s0], s_sub])

    def first(x: float) -> float:
        hit = np.flatnonzero(s >= x)
        if not hit.size:
            return float("inf")
        k = int(hit[0])
        if k == 0:
            return 0.0
        frac = (x - s[k - 1]) / (s[k] - s[k - 1])
        return float(times[k - 1] + frac * (times[k] - times[k - 1]))

    return first(x_in), first(x_out)


def test_planned_occupancy_intervals_do_not_overlap_and_the_later_one_waits() -> None:
    """W->E would arrive 0.25 s after S->N: it is ordered second, and in the rolled-out
    plan it enters only once S->N has left, with the margin."""
    pl = TscPlanner(MAP)
    a = VehicleSnapshot("a", "cav", SN, SN_IN - 10.0, 8.0)
    b = VehicleSnapshot("b", "cav", WE, WE_IN - 12.0, 8.0)
    plan = pl.plan([a, b], 0.0)
    assert pl.orders == {("a", "b"): "a"}
    h = pl.horizon
    ro = rollout(np.array([a.s_m, b.s_m]), np.array([a.v_mps, b.v_mps]), plan.accel, h)
    a_in, a_out = interval(a.s_m, ro.s_sub[0], SN_IN, SN_OUT, h)
    b_in, _ = interval(b.s_m, ro.s_sub[1], WE_IN, WE_OUT, h)
    assert a_in < 1.5 and a_out < h.duration_s  # the first drives through at once
    # the plan's steps carry mean accelerations of the profile: its rollout is off the
    # profile by up to about 0.1 s here, well inside the margin
    assert b_in >= a_out + TscParams().margin_s - 0.15
    assert plan.accel[1, 0] < 0.0 < plan.accel[0, 0]


def test_an_order_once_chosen_is_kept() -> None:
    pl = TscPlanner(MAP)
    pl.plan([VehicleSnapshot("a", "cav", SN, SN_IN - 30.0, 8.0),
             VehicleSnapshot("b", "cav", WE, WE_IN - 32.0, 8.0)], 0.0)  # fmt: skip
    assert pl.orders == {("a", "b"): "a"}
    # b is now the nearer one, but both can still stop: the order stands
    pl.plan([VehicleSnapshot("a", "cav", SN, SN_IN - 30.0, 6.0),
             VehicleSnapshot("b", "cav", WE, WE_IN - 26.0, 8.0)], 0.1)  # fmt: skip
    assert pl.orders == {("a", "b"): "a"}
    pl.reset()
    assert pl.orders == {}


def test_a_cav_yields_to_an_hdv_standing_in_the_zone_and_passes_a_far_one() -> None:
    pl = TscPlanner(MAP)
    cav = VehicleSnapshot("c", "cav", SN, SN_IN - 20.0, 8.0)
    inside = VehicleSnapshot("h", "hdv", WE, WE_IN + 2.0, 0.0)
    plan = pl.plan([cav, inside], 0.0)
    h = pl.horizon
    ro = rollout(np.array([cav.s_m, inside.s_m]), np.array([8.0, 0.0]), plan.accel, h)
    assert ro.s_sub[0].max() < SN_IN  # it holds before the zone
    assert plan.accel[0, 0] < 0.0
    np.testing.assert_array_equal(plan.accel[1], 0.0)
    far = VehicleSnapshot("h", "hdv", WE, WE_IN - 40.0, 2.0)
    assert pl.plan([cav, far], 0.1).accel[0, 0] > 0.0  # it clears long before the HDV
