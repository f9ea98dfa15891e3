"""Prioritised MAPF over space-time reservations: the gap in a crossing, disjoint windows
(what every baseline keeps is in ``test_baselines.py``)."""

from __future__ import annotations

import numpy as np
import pytest

from solver.baselines import conflict_view
from solver.baselines._reservations import Profiles, constant_speed
from solver.baselines.mapf import MapfConfig, MapfPlanner
from solver.geometry import default_map
from tests.solver.baselines.helpers import snap, two_cavs_crossing

MAP = default_map()
BUFFER_S = MapfConfig().buffer_s


def overlap(a: tuple[float, float], b: tuple[float, float], gap_s: float = 0.0) -> bool:
    return not (a[1] + gap_s <= b[0] or b[1] + gap_s <= a[0])


def test_in_a_level_crossing_the_reserved_gap_holds() -> None:
    """S->N and W->E, the same distance out at the same speed: the one that waits its
    turn enters a buffer after the other left (the clean crossing: test_baselines.py)."""
    res = two_cavs_crossing(MapfPlanner(MAP), 30.0, 30.0)
    assert res.pet and min(e.pet_s for e in res.pet) >= BUFFER_S - 0.05  # the gap held


@pytest.mark.parametrize("lead_m", [0.0, 3.0])
def test_overlapping_windows_at_present_speeds_are_reserved_disjoint(lead_m: float) -> None:
    """Two CAVs that would meet in their zone at their speeds get windows a safety gap
    apart; the one nearer the box (or, as near, of the lower id) has priority and is not
    slowed."""
    vehicles = [snap("a", "S-N", 43.0, 8.0), snap("b", "W-E", 43.0 + lead_m, 8.0)]
    (z,) = conflict_view(MAP, vehicles)
    w_a0 = constant_speed(vehicles[0].s_m, 8.0).time_at(np.array([z.i_in, z.i_out]))[0]
    w_b0 = constant_speed(vehicles[1].s_m, 8.0).time_at(np.array([z.j_in, z.j_out]))[0]
    assert overlap(tuple(w_a0), tuple(w_b0))
    pl = MapfPlanner(MAP)
    plan = pl.plan(vehicles, 0.0)
    table = pl.last_table
    assert table is not None
    w_a, w_b = table.window(0, z.i_in, z.i_out), table.window(1, z.j_in, z.j_out)
    assert not overlap(w_a, w_b, BUFFER_S - 1e-9)
    first = pl.last_order[0]
    assert first == ("b" if lead_m > 0 else "a")  # nearer the box, or the lower id
    assert plan.accel[plan.row(first), 0] == pytest.approx(2.0)
    second = plan.row(pl.last_order[1])
    assert plan.accel[second, 0] < 0.0
    # the plan handed out is the reserved track: from the second step on, its speeds
    track = table.track(second)
    v_track = track.speed(pl.horizon.tau_end)[0]
    assert plan.v_mps[second, 1:] == pytest.approx(v_track[1:], abs=1e-9)


def test_a_human_has_priority_at_constant_speed() -> None:
    """The human is planned for at its present speed and never asked to yield, even
    when the CAV is nearer the box; the CAV keeps a gap to the human's widened window."""
    vehicles = [snap("h", "W-E", 42.0, 8.0, "hdv"), snap("c", "S-N", 44.0, 8.0)]
    pl = MapfPlanner(MAP)
    plan = pl.plan(vehicles, 0.0)
    np.testing.assert_array_equal(plan.accel[plan.row("h")], 0.0)
    (z,) = conflict_view(MAP, vehicles)
    table = pl.last_table
    assert table is not None
    t_in, t_out = constant_speed(42.0, 8.0).time_at(np.array([z.i_in, z.i_out]))[0]
    margin = MapfConfig().hdv_margin_s
    w_h = table.window(0, z.i_in, z.i_out)
    assert w_h == pytest.approx((t_in - margin, t_out + margin))
    assert not overlap(w_h, table.window(1, z.j_in, z.j_out), BUFFER_S - 1e-9)


def test_a_cav_behind_a_standing_human_stays_behind_it() -> None:
    """Same lane, the human stopped at the line: the CAV's reserved track keeps the
    follow gap to the human's (standing) prediction."""
    stop = MAP.paths[MAP.route_index("S", "N")].stop_line_s
    vehicles = [
        snap("h", "S-N", stop, 0.0, "hdv"),
        snap("c", "S-N", stop - 25.0, 8.0),
        snap("x", "W-E", stop - 10.0, 8.0),  # a crossing car, so that there is a search
    ]
    pl = MapfPlanner(MAP)
    plan = pl.plan(vehicles, 0.0)
    assert plan.accel[1, 0] < 0.0
    table = pl.last_table
    assert table is not None
    track: Profiles = table.track(1)
    s = track.position(np.arange(0.0, 30.0, 0.1))[0]
    assert s.max() <= stop - MapfConfig().follow_gap_m + 1e-6
