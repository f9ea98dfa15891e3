"""First-come-first-served reservations (AIM): the buffer in a crossing, the order of
arrival (what every baseline keeps is in ``test_baselines.py``)."""

from __future__ import annotations

import numpy as np
import pytest

from solver.baselines import conflict_view
from solver.baselines._reservations import constant_speed
from solver.baselines.fcfs import FcfsConfig, FcfsPlanner
from solver.geometry import default_map
from solver.planning import VehicleSnapshot
from tests.solver.baselines.helpers import snap, two_cavs_crossing

MAP = default_map()
BUFFER_S = FcfsConfig().buffer_s


def shared_windows(
    pl: FcfsPlanner, vehicles: list[VehicleSnapshot]
) -> list[tuple[int, tuple[float, float], int, tuple[float, float]]]:
    """(first row, its window, second row, its window) of every zone two share [s]."""
    table = pl.last_table
    assert table is not None
    out = []
    for z in conflict_view(MAP, vehicles):
        out.append(
            (z.i, table.window(z.i, z.i_in, z.i_out), z.j, table.window(z.j, z.j_in, z.j_out))
        )
    return out


def test_in_a_level_crossing_the_buffer_holds_and_the_lower_id_goes_first() -> None:
    """S->N and W->E, the same distance out at the same speed: the one that waits its
    turn enters a buffer after the other left (the clean crossing: test_baselines.py)."""
    res = two_cavs_crossing(FcfsPlanner(MAP), 30.0, 30.0)
    assert res.pet and min(e.pet_s for e in res.pet) >= BUFFER_S - 0.05  # the buffer held
    assert all(e.first == 0 for e in res.pet)  # a tie in arrival goes to the lower id


def test_the_earlier_arrival_is_served_first_and_the_later_one_yields() -> None:
    vehicles = [snap("b", "W-E", 42.0, 8.0), snap("a", "S-N", 45.0, 8.0)]  # a is 3 m closer
    # at their present speeds the two would be in their shared zone together
    (z,) = conflict_view(MAP, vehicles)
    t_b = constant_speed(42.0, 8.0).time_at(np.array([z.i_in, z.i_out]))[0]
    t_a = constant_speed(45.0, 8.0).time_at(np.array([z.j_in, z.j_out]))[0]
    assert t_a[0] < t_b[1] and t_b[0] < t_a[1]
    pl = FcfsPlanner(MAP)
    plan = pl.plan(vehicles, 0.0)
    assert pl.last_order == ("a", "b")
    ((_, w_b, _, w_a),) = shared_windows(pl, vehicles)
    assert w_b[0] >= w_a[1] + BUFFER_S - 1e-9  # b's window starts a buffer after a's ends
    assert plan.accel[plan.row("a"), 0] == pytest.approx(2.0)  # the first goes on freely
    assert plan.accel[plan.row("b"), 0] < 0.0  # the later one slows down for it
    # the plan handed out is the granted profile: from the second step on, its speeds
    assert pl.last_table is not None
    v_track = pl.last_table.track(0).speed(pl.horizon.tau_end)[0]
    assert plan.v_mps[0, 1:] == pytest.approx(v_track[1:], abs=1e-9)


def test_the_order_is_kept_by_id_until_reset() -> None:
    """Once placed, a vehicle keeps its place even when the other would now arrive first;
    reset forgets the order."""
    pl = FcfsPlanner(MAP)
    pl.plan([snap("a", "S-N", 45.0, 8.0), snap("b", "W-E", 42.0, 8.0)], 0.0)
    later = [snap("a", "S-N", 46.0, 3.0), snap("b", "W-E", 50.0, 10.0)]  # b now ahead
    plan = pl.plan(later, 0.1)
    assert pl.last_order == ("a", "b")
    ((_, w_a, _, w_b),) = shared_windows(pl, later)
    assert w_b[0] >= w_a[1] + BUFFER_S - 1e-9
    assert plan.accel[plan.row("b"), 0] < 0.0
    pl.reset()
    pl.plan(later, 0.2)
    assert pl.last_order == ("b", "a")


def test_a_lane_follower_never_comes_before_its_leader() -> None:
    """The follower is faster, so its own free-flow arrival would be earlier."""
    pl = FcfsPlanner(MAP)
    pl.plan([snap("lead", "S-N", 45.0, 3.0), snap("tail", "S-N", 36.0, 10.0)], 0.0)
    assert pl.last_order == ("lead", "tail")


def test_a_human_holds_its_constant_speed_window_and_the_cav_plans_around_it() -> None:
    """A human gets no request: its row is the constant-speed prediction, its window is
    that prediction's widened by the margin, and the CAV keeps clear of it."""
    vehicles = [snap("h", "W-E", 40.0, 8.0, "hdv"), snap("c", "S-N", 44.0, 8.0)]
    pl = FcfsPlanner(MAP)
    plan = pl.plan(vehicles, 0.0)
    np.testing.assert_array_equal(plan.accel[plan.row("h")], 0.0)
    assert pl.last_order == ("c",)
    (z,) = conflict_view(MAP, vehicles)
    t_in, t_out = constant_speed(40.0, 8.0).time_at(np.array([z.i_in, z.i_out]))[0]
    margin = FcfsConfig().hdv_margin_s
    ((_, w_h, _, w_c),) = shared_windows(pl, vehicles)
    assert w_h == pytest.approx((t_in - margin, t_out + margin))
    assert w_c[0] >= w_h[1] + BUFFER_S - 1e-9 or w_c[1] + BUFFER_S <= w_h[0] + 1e-9
