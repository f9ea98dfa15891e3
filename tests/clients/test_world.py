"""The ground truth: footprints, collisions, PET, delay and success on hand-made cases."""

from __future__ import annotations

import numpy as np
import pytest

from clients.scenario import Scenario, ScenarioVehicle
from clients.world import World, footprints, overlapping_pairs, pet_events
from solver.geometry import default_map

MAP = default_map()


def rect(cx: float, cy: float, heading: float, length: float = 4.0, width: float = 2.0):
    c, s = np.cos(heading), np.sin(heading)
    local = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * [length / 2, width / 2]
    return np.array([cx, cy]) + local @ np.array([[c, s], [-s, c]])


def pairs(*rects: np.ndarray) -> list[tuple[int, int]]:
    return [tuple(map(int, p)) for p in overlapping_pairs(np.stack(rects))]


def test_overlapping_footprints_collide() -> None:
    assert pairs(rect(0, 0, 0), rect(3.9, 0, 0)) == [(0, 1)]  # 0.1 m of bumper
    assert pairs(rect(0, 0, 0), rect(0, 1.9, 0)) == [(0, 1)]  # side by side, 0.1 m
    assert pairs(rect(0, 0, 0), rect(1.0, 1.0, np.pi / 2)) == [(0, 1)]  # crossing


def test_touching_or_apart_footprints_do_not() -> None:
    assert pairs(rect(0, 0, 0), rect(4.0, 0, 0)) == []  # bumpers touch
    assert pairs(rect(0, 0, 0), rect(0, 2.0, 0)) == []  # sides touch
    assert pairs(rect(0, 0, 0), rect(10.0, 0, 0)) == []
    # bounding boxes overlap, the rotated rectangles do not: only a separating axis
    # of the rotated one tells them apart
    assert pairs(rect(0, 0, 0), rect(3.6, 2.6, np.pi / 4)) == []


def test_three_vehicles_only_the_overlapping_pair() -> None:
    assert pairs(rect(0, 0, 0), rect(20, 0, 0), rect(22, 1, 0.3)) == [(1, 2)]


def test_footprint_follows_the_path() -> None:
    p = MAP.route_index("S", "N")
    path = MAP.paths[p]
    x, y, h = path.pose(40.0)
    corners = footprints(MAP, np.array([p]), np.array([40.0]))[0]
    assert np.allclose(corners.mean(axis=0), [x, y])
    along = np.array([np.cos(h), np.sin(h)])
    proj = (corners - [x, y]) @ along
    assert np.allclose(sorted(proj), [-2, -2, 2, 2])


def crossing_pair() -> tuple[int, int, int]:
    """Two paths with a crossing zone, and its row in the conflict table."""
    ct = MAP.conflicts
    for r in range(ct.n_zones):
        if ct.zone_kind[r] == 0:
            return int(ct.zone_pa[r]), int(ct.zone_pb[r]), r
    raise AssertionError("no crossing in the default map")


def test_pet_on_hand_computed_trajectories() -> None:
    pa, pb, r = crossing_pair()
    ct = MAP.conflicts
    a_in, a_out, b_in = ct.zone_a_in[r], ct.zone_a_out[r], ct.zone_b_in[r]
    times = np.arange(0.0, 20.0001, 0.1)
    s_a = (a_in - 20.0) + 10.0 * times  # leaves its zone at (a_out - a_in + 20) / 10
    s_b = (b_in - 40.0) + 5.0 * times  # enters its zone at 8 s
    ev = [e for e in pet_events(MAP, times, np.stack([s_a, s_b], 1), np.array([pa, pb]))]
    ev = [e for e in ev if e.zone_row == r]
    assert len(ev) == 1
    first_out = (a_out - a_in + 20.0) / 10.0
    assert ev[0].first == 0 and ev[0].second == 1
    assert ev[0].first_out_s == pytest.approx(first_out, abs=1e-9)
    assert ev[0].second_in_s == pytest.approx(8.0, abs=1e-9)
    assert ev[0].pet_s == pytest.approx(8.0 - first_out, abs=1e-9)


def test_pet_is_negative_when_both_are_inside_at_once() -> None:
    pa, pb, r = crossing_pair()
    ct = MAP.conflicts
    times = np.arange(0.0, 20.0001, 0.1)
    s_a = (ct.zone_a_in[r] - 10.0) + 5.0 * times  # inside from 2 s
    s_b = (ct.zone_b_in[r] - 12.0) + 5.0 * times  # inside from 2.4 s, before a leaves
    ev = [e for e in pet_events(MAP, times, np.stack([s_a, s_b], 1), np.array([pa, pb]))]
    assert any(e.zone_row == r and e.pet_s < 0 for e in ev)


def scenario(*vehicles: tuple[str, float, float]) -> Scenario:
    return Scenario(
        seed=0,
        vehicles=tuple(
            ScenarioVehicle(f"v{k}", "cav", MAP.route_index(r[0], r[2]), s, v)
            for k, (r, s, v) in enumerate(vehicles)
        ),
    )


def test_delay_of_a_vehicle_at_half_its_desired_speed() -> None:
    w = World(MAP, scenario(("S-N", 40.0, 5.0)), v_desired_mps=10.0)
    while not w.done():
        w.step(np.zeros(1))
    res = w.result()
    distance = w.zone_exit_m[0] - 40.0
    assert res.success and not res.collided
    assert res.delay_s[0] == pytest.approx(distance / 5.0 - distance / 10.0, abs=1e-6)


def test_free_flow_has_no_delay_and_clears() -> None:
    w = World(MAP, scenario(("S-N", 40.0, 10.0), ("E-W", 45.0, 10.0)))
    while not w.done():
        w.step(np.zeros(2))
    res = w.result()
    assert np.allclose(res.delay_s, 0.0, atol=1e-6)
    assert res.cleared and res.time_s == pytest.approx(
        max((w.box_exit_m - [40.0, 45.0]) / 10.0), abs=1e-6
    )


def test_a_rear_end_collision_is_recorded_and_fails_the_run() -> None:
    w = World(MAP, scenario(("S-N", 50.0, 0.0), ("S-N", 40.0, 10.0)))
    for _ in range(20):
        w.step(np.array([0.0, 0.0]))
    res = w.result()
    assert res.collided and not res.success
    (i, j, t), *_ = res.collisions
    assert (i, j) == (0, 1) and t == pytest.approx(0.6, abs=0.1 + 1e-9)  # 6 m gap at 10 m/s


def test_a_stalled_run_fails_and_says_so() -> None:
    w = World(MAP, scenario(("S-N", 40.0, 0.0)), time_limit_s=5.0)
    while not w.done():
        w.step(np.zeros(1))
    res = w.result()
    assert not res.cleared and not res.success and not res.collided
    assert np.isnan(res.box_exit_s[0]) and res.time_s == 5.0


def test_speed_never_goes_below_zero() -> None:
    w = World(MAP, scenario(("S-N", 40.0, 0.5)))
    w.step(np.array([-6.0]))  # stops after 0.083 s of the 0.1 s step, and stays
    assert w.v[0] == 0.0 and w.s[0] == pytest.approx(40.0 + 0.5**2 / 12.0)
    w.step(np.array([-6.0]))
    assert w.v[0] == 0.0 and w.s[0] == pytest.approx(40.0 + 0.5**2 / 12.0)
    with pytest.raises(ValueError):
        w.step(np.array([np.nan]))


def arriving(*vehicles: tuple[str, float, float, float]) -> Scenario:
    """Vehicles (route, s, v, arrival time) of a flow."""
    return Scenario(0, tuple(
        ScenarioVehicle(f"v{k}", "cav", MAP.route_index(r[0], r[2]), s, v, arrive_s=t)
        for k, (r, s, v, t) in enumerate(vehicles)
    ))  # fmt: skip


def test_a_vehicle_of_a_flow_is_nowhere_until_it_arrives() -> None:
    w = World(MAP, arriving(("S-N", 0.0, 8.0, 1.0)))
    assert not w.present[0] and w.inside().size == 0 and w.snapshot()[1] == []
    for _ in range(9):
        w.step(np.array([2.0]))  # an absent vehicle's acceleration is not applied
    assert not w.present[0] and w.v[0] == 0.0
    w.step(np.array([2.0]))  # t = 1.0: it gets on at its own place and speed
    assert w.present[0] and w.s[0] == 0.0 and w.v[0] == 8.0
    assert w.entered_s[0] == pytest.approx(1.0)
    while w.s[0] < w.zone_entry_m[0]:
        assert w.inside().size == 0  # on the map, not yet in the RSU's zone
        w.step(np.zeros(1))
    assert list(w.inside()) == [0]


def test_an_arrival_waits_for_room_in_its_lane_and_its_delay_counts_the_wait() -> None:
    # a vehicle stands 3 m past the lane's start: the arrival at 0.5 s cannot get in
    w = World(MAP, arriving(("S-N", 3.0, 0.0, 0.0), ("S-N", 0.0, 10.0, 0.5)), v_desired_mps=10.0)
    for _ in range(20):
        w.step(np.zeros(2))
    assert not w.present[1] and w.n_collisions == 0
    while not w.present[1]:
        w.step(np.array([3.0, 0.0]))  # the leader drives off
    gap = w.s[0] - w.s[1]
    assert gap >= 6.0 + (10.0**2 - w.v[0] ** 2) / 6.0 - 1e-9  # the sampler's safe gap
    while not w.done():
        w.step(np.array([3.0 if w.v[0] < 10 else 0.0, 0.0]))
    res = w.result()
    assert res.success and res.entered_s[1] > 2.0
    # at its desired speed from its arrival, all of its delay is the wait to get in
    assert res.delay_s[1] == pytest.approx(res.entered_s[1] - 0.5, abs=1e-6)
    assert res.throughput_vph == pytest.approx(3600 * 2 / res.time_s)


def test_a_scenario_without_arrivals_is_there_from_the_start() -> None:
    w = World(MAP, scenario(("S-N", 40.0, 5.0), ("E-W", 45.0, 10.0)))
    assert w.present.all() and np.array_equal(w.entered_s, [0.0, 0.0])
    assert sorted(w.inside()) == [0, 1]
