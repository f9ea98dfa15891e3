"""The fallback keeps the box clear: a committed vehicle drives out of it (from a
standstill too) unless a zone ahead is occupied, and everyone keeps behind the car
ahead in its lane."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from clients.drivers import CavDriver
from solver.fallback import CAV_FOLLOW, CLEAR_SPEED_MPS, leader_gap, stop_before_next_zone
from solver.geometry import default_map

MAP = default_map()
S_N, W_E, N_S = MAP.route_index("S", "N"), MAP.route_index("W", "E"), MAP.route_index("N", "S")
CT = MAP.conflicts


def _zone(pa: int, pb: int) -> int:
    rows = CT.zones_for(pa, pb)
    assert rows.size, "these two routes cross"
    return int(rows[0])


def test_a_vehicle_standing_inside_a_zone_moves_off_to_clear_it() -> None:
    z = _zone(S_N, W_E)
    inside = 0.5 * (CT.zone_a_in[z] + CT.zone_a_out[z])
    # the crossing one waits before its side of the zone
    fb = stop_before_next_zone(MAP, [S_N, W_E], [inside, CT.zone_b_in[z] - 10.0], [0.0, 0.0])
    assert fb.committed[0] and fb.accel[0] > 0.5  # it was 0 before: standing there for good
    assert not fb.committed[1] and fb.accel[1] == 0.0  # the other holds still


def test_a_committed_vehicle_stops_before_a_zone_someone_is_inside() -> None:
    z = _zone(S_N, W_E)
    # S->N 4 m before its side of the zone; the W->E car before, then inside, its own
    s_sn = CT.zone_a_in[z] - 4.0
    fb_free = stop_before_next_zone(MAP, [S_N, W_E], [s_sn, CT.zone_b_in[z] - 20.0], [9.0, 0.0])
    assert fb_free.committed[0]  # 4 m from the zone at 9 m/s: cannot stop, goes on
    assert fb_free.accel[0] >= 0.0
    taken = stop_before_next_zone(MAP, [S_N, W_E], [s_sn, CT.zone_b_in[z] + 1.0], [9.0, 0.0])
    # the zone ahead is occupied, so braking at the bound is all it can do
    assert taken.accel[0] == -6.0
    slow = stop_before_next_zone(MAP, [S_N, W_E], [s_sn, CT.zone_b_in[z] + 1.0], [2.0, 0.0])
    assert not slow.committed[0] and slow.accel[0] < 0.0  # free to stop: stops before it


def test_the_fallback_keeps_behind_the_car_ahead_in_the_lane() -> None:
    # two on the same route, 3 m bumper to bumper, the leader standing
    s_lead = 20.0
    s_follow = s_lead - MAP.vehicle_length_m - 3.0
    gap = leader_gap(MAP, [S_N, S_N], [s_follow, s_lead], [8.0, 0.0], 0)
    assert gap is not None and abs(gap[0] - 3.0) < 1e-9 and gap[1] == 0.0
    fb = stop_before_next_zone(MAP, [S_N, S_N, W_E], [s_follow, s_lead, 0.0], [8.0, 0.0, 0.0])
    behind = float(CAV_FOLLOW.follow(8.0, 0.0, 3.0, max(8.0, CLEAR_SPEED_MPS)))
    assert fb.accel[0] == max(min(behind, -64.0 / (2 * (fb.stop_at_m[0] - s_follow))), -6.0)


VEHICLE = st.tuples(st.sampled_from([S_N, W_E, N_S]), st.floats(0.0, 120.0), st.floats(0.0, 12.0))


@settings(max_examples=200, deadline=None)
@given(st.lists(VEHICLE, min_size=1, max_size=6))
def test_fallback_commands_are_bounded_and_only_committed_vehicles_speed_up(
    vehicles: list[tuple[int, float, float]],
) -> None:
    path, s, v = (np.array(x) for x in zip(*vehicles, strict=True))
    fb = stop_before_next_zone(MAP, path, s, v)
    assert np.all(np.isfinite(fb.accel))
    assert np.all(fb.accel >= -6.0) and np.all(fb.accel <= CAV_FOLLOW.a_max_mps2)
    # a vehicle free to stop never speeds up
    assert np.all(fb.accel[~fb.committed] <= 0.0)
    # nobody below the clearing speed is told to speed up past it
    fast = v >= CLEAR_SPEED_MPS
    assert np.all(fb.accel[fast & fb.committed] <= 1e-12)


def test_the_fallbacks_car_following_is_the_cavs_own_cruise_control() -> None:
    assert CavDriver().params.idm == CAV_FOLLOW
