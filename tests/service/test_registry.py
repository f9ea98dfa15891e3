"""What the RSU keeps of each vehicle: ordering by seq, map matching, staleness, zone."""

from __future__ import annotations

import math

import pytest

from service.errors import Rejected
from service.registry import Registry
from tests.service.conftest import MAP, S_N, W_E, state


def test_the_registry_keeps_the_latest_state_and_map_matches_it() -> None:
    reg = Registry(MAP, stale_after_s=1.0)
    tr = reg.ingest(state("a", S_N, 50.0, 8.0, seq=3), now_s=10.0)
    assert tr.path_index == S_N and tr.s_m == pytest.approx(50.0, abs=1e-6) and tr.in_zone
    with pytest.raises(Rejected) as old:
        reg.ingest(state("a", S_N, 51.0, 8.0, seq=3), now_s=10.05)  # a replay
    assert old.value.reason == "stale_seq" and old.value.vehicle_id == "a"
    reg.ingest(state("a", S_N, 51.0, 8.0, seq=4), now_s=10.1)
    # the snapshot extrapolates to the tick: 0.1 s at 8 m/s
    (snap,) = reg.snapshot(now_s=10.2)
    assert snap.s_m == pytest.approx(51.8, abs=1e-6) and snap.v_mps == 8.0 and snap.seq == 4
    # stale: out of the snapshot, then forgotten; a restarted sender (seq 0) is taken back
    assert reg.snapshot(now_s=11.2) == [] and reg.prune(now_s=11.2) == ["a"]
    reg.ingest(state("a", S_N, 60.0, 8.0, seq=0), now_s=11.3)
    assert len(reg) == 1


def test_a_pose_off_every_route_of_its_intent_is_rejected() -> None:
    good = state("b", S_N, 50.0, 8.0, seq=1)
    far = good.model_copy(update={"x": good.x + 20.0})
    with pytest.raises(Rejected) as exc:
        Registry(MAP).ingest(far, now_s=0.0)
    assert exc.value.reason == "off_map" and "from every route S->N" in exc.value.detail
    # the lateral tolerance is the registry's setting
    Registry(MAP, max_lateral_m=25.0).ingest(far, now_s=0.0)


def test_the_heading_tolerance_refuses_a_vehicle_facing_off_its_route() -> None:
    good = state("b", S_N, 50.0, 8.0, seq=1)
    backwards = good.model_copy(update={"heading": good.heading + math.pi})
    Registry(MAP).ingest(backwards, now_s=0.0)  # by default no heading is refused
    strict = Registry(MAP, max_heading_error_rad=math.radians(45.0))
    strict.ingest(good.model_copy(update={"heading": good.heading + 0.5}), now_s=0.0)
    with pytest.raises(Rejected) as exc:
        strict.ingest(backwards.model_copy(update={"seq": 2}), now_s=0.0)
    assert exc.value.reason == "off_map" and "180 deg off route" in exc.value.detail


def test_vehicles_outside_the_cooperation_zone_stay_out_of_the_plan() -> None:
    reg = Registry(MAP)
    path = MAP.paths[S_N]
    reach = MAP.cooperation_radius_m - MAP.box_half_m
    reg.ingest(state("far", S_N, path.box_entry_s - reach - 1.0, 8.0, 1), now_s=0.0)
    reg.ingest(state("gone", S_N, path.box_exit_s + reach + 1.0, 8.0, 1), now_s=0.0)
    reg.ingest(state("in", W_E, 60.0, 8.0, 1), now_s=0.0)
    assert [v.vehicle_id for v in reg.snapshot(now_s=0.0)] == ["in"]
    assert reg.get("gone") is not None and reg.get("gone").exited  # type: ignore[union-attr]


def test_warming_up_keeps_nothing() -> None:
    reg = Registry(MAP)
    reg.warm_up()
    assert len(reg) == 0
