"""The decision step breaks a mutual wait: connected vehicles crawling in the box under a
feasible plan, each waiting on vehicles that wait too, are let go one crossing-free set
at a time, the rest held still, and none across a vehicle that the fallback drives
through the box anyway; a vehicle that waits for one driving through is left to its
plan."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from solver.advice import AdviceConfig, Waits, WaitWatch, decide
from solver.apg import APGPlanner
from solver.fallback import stop_before_next_zone
from solver.geometry import default_map
from solver.planning import VehicleSnapshot
from tests.helpers import case_18_stall, case_35_break

MAP = default_map()
CT = MAP.conflicts


def _snap(rows: list[tuple[str, int, float, float]], kind: str = "cav") -> list[VehicleSnapshot]:
    return [VehicleSnapshot(vid, kind, p, s, v, 0.0) for vid, p, s, v in rows]


def _crosses(a: VehicleSnapshot, b: VehicleSnapshot) -> bool:
    return any(a.s_m < CT.zone_a_out[r] and b.s_m < CT.zone_b_out[r]
               for r in CT.zones_for(a.path_index, b.path_index))  # fmt: skip


@pytest.fixture(scope="module")
def stall() -> tuple[list[VehicleSnapshot], object]:
    snap = case_18_stall(MAP)
    plan = APGPlanner(MAP).plan(snap, 0.0)
    return snap, plan


def test_the_stall_is_a_real_one() -> None:
    """The four routes are the case's and all are past their stop lines."""
    snap = case_18_stall(MAP)
    for v in snap:
        assert MAP.paths[v.path_index].stop_line_s <= v.s_m < MAP.paths[v.path_index].box_exit_s
    assert sum(_crosses(a, b) for a in snap for b in snap if a is not b) >= 6


def test_a_long_crawl_in_the_box_breaks_the_plan(stall: tuple) -> None:
    snap, plan = stall
    assert decide(MAP, snap, plan).mode == "optimal"  # no waits given: nothing looked for
    short = decide(MAP, snap, plan, waits=Waits((1.0,) * 4))
    assert short.mode == "optimal" and not short.released
    d = decide(MAP, snap, plan, waits=Waits((5.0,) * 4))
    assert (d.mode, d.cause) == ("fallback", "mutual_wait")
    assert d.released, "someone is let go"
    let_go = [v for v in snap if v.vehicle_id in d.released]
    assert not any(_crosses(a, b) for a in let_go for b in let_go if a is not b)
    accel = {a.vehicle_id: a.accel_mps2 for a in d.advice}
    for v in snap:
        if v.vehicle_id in d.released:
            assert accel[v.vehicle_id] > 0.5  # drives out of the box
        else:
            assert accel[v.vehicle_id] <= 0.0  # held where it is
    # the one let go is the one nearest to leaving the box
    left = {v.vehicle_id: MAP.paths[v.path_index].box_exit_s - v.s_m for v in snap}
    assert min(left, key=left.__getitem__) in d.released


def test_the_released_keep_clearing_until_out_of_the_box(stall: tuple) -> None:
    snap, plan = stall
    first = decide(MAP, snap, plan, waits=Waits((5.0,) * 4))
    # a tick later they drive (no crawl any more), the others still crawl
    moved = [VehicleSnapshot(v.vehicle_id, v.kind, v.path_index, v.s_m + 0.3, 3.0, 2.0)
             if v.vehicle_id in first.released else v for v in snap]  # fmt: skip
    crawl = tuple(0.0 if v.vehicle_id in first.released else 5.1 for v in snap)
    again = decide(MAP, moved, plan, waits=Waits(crawl, first.released))
    assert again.cause == "mutual_wait" and first.released <= again.released
    # out of the box: forgotten, the plan is back
    out_s = [MAP.paths[v.path_index].box_exit_s + 5.0 for v in snap]
    gone = [VehicleSnapshot(v.vehicle_id, v.kind, v.path_index, s, 9.0, 0.0)
            for v, s in zip(snap, out_s, strict=True)]  # fmt: skip
    plan_gone = APGPlanner(MAP).plan(gone, 0.0)
    back = decide(MAP, gone, plan_gone, waits=Waits((0.0,) * 4, first.released))
    assert back.mode == "optimal" and not back.released


def test_waiting_for_a_car_driving_through_is_no_mutual_wait() -> None:
    """A CAV crawling in the box while a crossing car drives towards their zone waits
    for something that will pass: its plan stands."""
    s_n, w_e = MAP.route_index("S", "N"), MAP.route_index("W", "E")
    z = int(CT.zones_for(s_n, w_e)[0])
    snap = _snap([("c", s_n, CT.zone_a_in[z] - 2.0, 0.3), ("h", w_e, CT.zone_b_in[z] - 12.0, 9.0)])
    snap[1] = VehicleSnapshot("h", "hdv", w_e, CT.zone_b_in[z] - 12.0, 9.0, 0.0)
    assert MAP.paths[s_n].stop_line_s <= snap[0].s_m
    plan = APGPlanner(MAP).plan(snap, 0.0)
    d = decide(MAP, snap, plan, waits=Waits((10.0, 0.0)))
    assert d.cause != "mutual_wait" and not d.released
    # the same car standing before the zone, waiting for the CAV: that is one
    standing = [snap[0], VehicleSnapshot("h", "hdv", w_e, CT.zone_b_in[z] - 1.0, 0.0, 0.0)]
    plan = APGPlanner(MAP).plan(standing, 0.0)
    d = decide(MAP, standing, plan, waits=Waits((10.0, 10.0)))
    assert d.cause == "mutual_wait" and d.released == {"c"}


def test_humans_are_never_released_and_wait_s_inf_switches_it_off(stall: tuple) -> None:
    snap, plan = stall
    humans = [VehicleSnapshot(v.vehicle_id, "hdv", v.path_index, v.s_m, v.v_mps, 0.0) for v in snap]
    d = decide(MAP, humans, APGPlanner(MAP).plan(humans, 0.0), waits=Waits((9.0,) * 4))
    assert d.mode == "optimal" and not d.released
    off = decide(MAP, snap, plan, config=AdviceConfig(wait_s=math.inf), waits=Waits((1e9,) * 4))
    assert off.mode == "optimal"


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 3.0), st.booleans()), min_size=1, max_size=30))
def test_the_watch_counts_each_vehicles_crawl(steps: list[tuple[float, bool]]) -> None:
    """Time since the vehicle last drove at crawl_mps or faster; 0 while it does; a
    vehicle absent from a snapshot is forgotten."""
    watch = WaitWatch()
    t, since = 0.0, None
    for v, present in steps:
        t += 0.1
        snap = _snap([("a", 0, 50.0, v)]) if present else []
        w = watch.waits(t, snap)
        if not present:
            since = None
            assert w.crawling_s == ()
            continue
        if v < watch.crawl_mps:
            since = t if since is None else since
            assert w.crawling_s[0] == pytest.approx(t - since)
        else:
            since = None
            assert w.crawling_s[0] == 0.0


def test_holding_stops_a_vehicle_and_clearing_commits_it() -> None:
    s_n, w_e = MAP.route_index("S", "N"), MAP.route_index("W", "E")
    z = int(CT.zones_for(s_n, w_e)[0])
    path, s, v = [s_n, w_e], [CT.zone_a_in[z] - 3.0, CT.zone_b_in[z] - 3.0], [0.5, 0.5]
    plain = stop_before_next_zone(MAP, path, s, v)
    assert not plain.committed.any()  # both free to stop before the zone
    fb = stop_before_next_zone(MAP, path, s, v, clearing=[True, False], holding=[False, True])
    assert fb.committed[0] and fb.accel[0] > 0.5
    assert fb.accel[1] == pytest.approx(-2.0 * 0.5 / 0.5)
    still = stop_before_next_zone(MAP, path, s, [0.5, 0.0], holding=[False, True])
    assert still.accel[1] == 0.0 and np.isfinite(still.accel).all()


def test_no_waiter_is_let_go_across_a_committed_vehicle_driving_through() -> None:
    """The soak's case 35: v4 has crawled at its stop line long enough to be let go, but
    v6, moving inside the box, is committed (the fallback a break hands everyone to
    drives it out) and crosses v4's path.  Letting v4 go put both in one zone at once."""
    snap, crawl = case_35_break(MAP)
    by_id = {v.vehicle_id: k for k, v in enumerate(snap)}
    v4, v6 = snap[by_id["v4"]], snap[by_id["v6"]]
    assert crawl[by_id["v4"]] >= AdviceConfig().wait_s and _crosses(v4, v6)
    fb = stop_before_next_zone(MAP, [v.path_index for v in snap], [v.s_m for v in snap],
                               [v.v_mps for v in snap])  # fmt: skip
    assert fb.committed[by_id["v6"]] and v6.v_mps >= AdviceConfig().crawl_mps
    d = decide(MAP, snap, None, waits=Waits(crawl))
    assert "v4" not in d.released
    accel = {a.vehicle_id: a.accel_mps2 for a in d.advice}
    assert accel["v4"] <= 0.0  # it stays where it is while v6 clears


def test_one_let_go_stops_again_when_a_human_it_crosses_pulls_away() -> None:
    """SUMO's case 11 in real time: CAV v5 (W->E) was let go from its line while human
    v0 (N->S) stood at the box; v0 then pulled away, and v5, still clearing, drove into
    him in their zone (v5 at 79.1 m, v0 at 84.8 m of their paths, 3.0 s before)."""
    w_e, n_s = MAP.route_index("W", "E", 0), MAP.route_index("N", "S", 1)
    cav = VehicleSnapshot("v5", "cav", w_e, 79.1, 2.75, 1.6)
    standing = [cav, VehicleSnapshot("v0", "hdv", n_s, 84.8, 0.0, 0.0)]
    pulling = [cav, VehicleSnapshot("v0", "hdv", n_s, 84.8, 2.6, 1.4)]
    assert _crosses(*pulling)
    kept = decide(MAP, standing, None, waits=Waits((0.0, 9.0), frozenset({"v5"})))
    assert kept.released == {"v5"}
    assert {a.vehicle_id: a.accel_mps2 for a in kept.advice}["v5"] > 0.0  # it clears
    d = decide(MAP, pulling, None, waits=Waits((0.0, 0.0), frozenset({"v5"})))
    assert not d.released
    assert {a.vehicle_id: a.accel_mps2 for a in d.advice}["v5"] < 0.0  # it stops again
    # one that can no longer stop before the zone goes on clearing
    inside = [VehicleSnapshot("v5", "cav", w_e, 87.0, 4.0, 0.0), pulling[1]]
    on = decide(MAP, inside, None, waits=Waits((0.0, 0.0), frozenset({"v5"})))
    assert on.released == {"v5"}


_REGION = [(p, MAP.paths[p].stop_line_s, MAP.paths[p].box_exit_s) for p in range(len(MAP.paths))]


@settings(max_examples=400, deadline=None)
@given(st.lists(st.tuples(st.integers(0, len(_REGION) - 1), st.floats(0.0, 1.0),
                          st.floats(0.0, 4.0), st.floats(0.0, 6.0), st.booleans(),
                          st.booleans()),
                min_size=2, max_size=8))  # fmt: skip
def test_whoever_a_break_lets_go_crosses_nobody_else_driving_through(
    rows: list[tuple[int, float, float, float, bool, bool]],
) -> None:
    """Each released vehicle shares no open zone with another released one, nor with a
    vehicle the fallback drives through the box (committed and moving), nor with a
    human who moves; one let go on an earlier tick may, once it can no longer stop
    before its zone (it is committed: it clears)."""
    snap, crawl, before = [], [], set()
    for k, (p, where, v, c, human, earlier) in enumerate(rows):
        _, lo, hi = _REGION[p]
        s = lo - 5.0 + where * (hi - lo + 5.0)  # from 5 m before the stop line to the exit
        snap.append(VehicleSnapshot(f"c{k}", "hdv" if human else "cav", p, s, v, 0.0))
        crawl.append(c if v < AdviceConfig().crawl_mps else 0.0)
        # let go on an earlier tick: a set that crossed none of its own when let go
        if earlier and not any(_crosses(snap[-1], snap[int(b[1:])]) for b in before):
            before.add(f"c{k}")
    d = decide(MAP, snap, None, waits=Waits(tuple(crawl), frozenset(before)))
    released = np.array([v.vehicle_id in d.released for v in snap])
    path, s_m, v_m = [v.path_index for v in snap], [v.s_m for v in snap], [v.v_mps for v in snap]
    fb = stop_before_next_zone(MAP, path, s_m, v_m, clearing=released)
    bound = stop_before_next_zone(MAP, path, s_m, v_m).committed  # by its own motion
    speed = np.array(v_m)
    human = np.array([v.kind != "cav" for v in snap])
    going = released | ((fb.committed | human) & (speed >= AdviceConfig().crawl_mps))
    for r in np.flatnonzero(released):
        if snap[r].vehicle_id in before and bound[r]:
            continue
        for o in np.flatnonzero(going):
            assert o == r or not _crosses(snap[r], snap[o]), (snap[r], snap[o])


def test_a_cav_queued_behind_a_standing_human_is_not_the_one_let_go() -> None:
    """SUMO's case 7: the CAV nearest to leaving the box stood behind a human who stood
    at the box; letting it go moved nothing and held the crossing CAV the human waited
    for.  The crossing one goes instead."""
    s_n, e_w = MAP.route_index("S", "N"), MAP.route_index("E", "W")
    snap = [VehicleSnapshot("h", "hdv", s_n, 84.0, 0.0, 0.0),
            VehicleSnapshot("b", "cav", s_n, 79.0, 0.0, 0.0),
            VehicleSnapshot("c", "cav", e_w, 77.0, 0.0, 0.0)]  # fmt: skip
    assert _crosses(snap[1], snap[2])
    d = decide(MAP, snap, None, waits=Waits((10.0, 10.0, 10.0)))
    assert d.released == {"c"}
