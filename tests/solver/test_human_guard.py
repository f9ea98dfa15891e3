"""The decision step's human guard: no CAV is sent first into a zone on a moving human's
braking for it; it stops at the box instead while it can (and whoever follows it in its
lane), and the check is made again every tick with the humans' new speeds."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from solver.advice import AdviceConfig, decide, human_guard
from solver.apg import APGPlanner
from solver.fallback import leader_of
from solver.geometry import default_map
from solver.planning import VehicleSnapshot
from tests.helpers import case_14_guard

MAP = default_map()
CT = MAP.conflicts


def _entry(plan_s: np.ndarray, s0: float, dt: float, x: float) -> float:
    s = np.concatenate([[s0], plan_s])
    k = int(np.argmax(s >= x))
    return float("inf") if s[k] < x else k * dt


def test_case_14_the_cav_sent_first_beside_a_moving_human_stops_instead() -> None:
    snap = case_14_guard(MAP)
    by_id = {v.vehicle_id: k for k, v in enumerate(snap)}
    plan = APGPlanner(MAP).plan(snap, 0.0)
    v4, v3 = by_id["v4"], by_id["v3"]
    (r,) = CT.zones_for(snap[v4].path_index, snap[v3].path_index)
    # the plan has v4 in their zone first, and counts on v3 braking for it
    assert _entry(plan.s_m[v4], snap[v4].s_m, plan.dt_s, CT.zone_a_in[r]) < _entry(
        plan.s_m[v3], snap[v3].s_m, plan.dt_s, CT.zone_b_in[r]
    )
    guard = human_guard(MAP, snap, plan)
    assert guard[v4] and guard[by_id["v1"]]  # v1 follows v4 in its lane
    d = decide(MAP, snap, plan)
    assert d.mode == "optimal" and d.plan is plan and {"v4", "v1"} <= d.guarded
    advice = {a.vehicle_id: a for a in d.advice}
    assert advice["v4"].mode == "fallback" and advice["v4"].accel_mps2 < 0.0
    # it stops short of the box: 0.5 m before it, at a constant deceleration
    stop_s = MAP.paths[snap[v4].path_index].box_entry_s - 0.5
    assert abs(snap[v4].s_m + snap[v4].v_mps ** 2 / (-2 * advice["v4"].accel_mps2) - stop_s) < 1e-6
    assert advice["v6"].mode == "optimal"  # the others keep the plan
    off = decide(MAP, snap, plan, config=AdviceConfig(human_guard=False))
    assert not off.guarded and {a.mode for a in off.advice} == {"optimal"}
    # had v3 stood at his line, nobody would be held for him
    standing = [replace(v, v_mps=0.0, a_mps2=0.0) if v.kind == "hdv" else v for v in snap]
    assert not human_guard(MAP, standing, APGPlanner(MAP).plan(standing, 0.0)).any()


_ROUTES = list(range(len(MAP.paths)))


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(_ROUTES), st.floats(40.0, 110.0),
                          st.floats(0.0, 10.0), st.sampled_from(["cav", "hdv", "chdv"])),
                min_size=2, max_size=6))  # fmt: skip
def test_who_the_guard_stops(rows: list[tuple[int, float, float, str]]) -> None:
    """Only connected vehicles, each able to stop short of the box at the guard's
    braking (or behind one stopped, in its lane), everyone behind a stopped one stopped
    too; with every human standing, nobody."""
    snap = [VehicleSnapshot(f"c{k}", kind, p, s, v, 0.0) for k, (p, s, v, kind) in enumerate(rows)]
    plan = APGPlanner(MAP).plan(snap, 0.0)
    guard = human_guard(MAP, snap, plan)
    path, s_m = [v.path_index for v in snap], [v.s_m for v in snap]
    cfg = AdviceConfig()
    for k, v in enumerate(snap):
        room = MAP.paths[v.path_index].box_entry_s - cfg.guard_stop_margin_m - v.s_m
        can_stop = v.v_mps**2 <= 2.0 * cfg.guard_brake_mps2 * room
        lead = leader_of(MAP, path, s_m, k)
        if v.kind != "hdv" and lead is not None and guard[lead[0]]:
            assert guard[k]
        if guard[k]:
            assert v.kind != "hdv"
            assert can_stop or (lead is not None and guard[lead[0]])
    crawl = cfg.crawl_mps
    if all(v.kind == "cav" or v.v_mps < crawl for v in snap):
        assert not guard.any()
