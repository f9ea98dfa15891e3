"""What the RSU keeps of each vehicle: ordering by seq, map matching, staleness, zone."""

from __future__ import annotations

import math
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from clients.wire import state_message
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


# --- plausibility (misbehaviour detection) ---------------------------------------


def _at(vid: str, s: float, v: float, seq: int, t: float, path: int = S_N, **kw: Any) -> Any:
    return state_message(MAP, vid, kw.pop("kind", "cav"), path, s, v, kw.pop("a", 0.0), seq,
                         t=t).model_copy(update=kw)  # fmt: skip


@pytest.mark.parametrize(
    ("change", "why"),
    [
        ({"t": 1e308}, "off the RSU's clock"),
        ({"t": 1.0}, "off the RSU's clock"),
        ({"t": "back"}, "t went back"),
        ({"seq": 10**12}, "seq leapt"),
        ({"s": 40.0 + 140.0}, "moved 140.0 m"),
        ({"v": 69.9}, "speed changed"),
        ({"kind": "hdv"}, "changed from a cav"),
        ({"path": W_E}, "changed from a cav from S"),
    ],
)
def test_an_implausible_state_is_rejected_and_the_last_good_one_kept(
    change: dict[str, Any], why: str
) -> None:
    """The probe's states, each after a good one 0.1 s before: each is refused with a
    reason that says what is wrong, and the vehicle stays where it was."""
    wall = 1_700_000_000.0
    reg = Registry(MAP, wall=lambda: wall)
    reg.ingest(_at("a", 40.0, 8.0, 1, wall - 0.1), now_s=0.0)
    kw: dict[str, Any] = {"vid": "a", "s": 40.8, "v": 8.0, "seq": 2, "t": wall}
    kw.update({k: v for k, v in change.items() if k in ("s", "v", "seq", "t")})
    if kw["t"] == "back":
        kw["t"] = wall - 0.5
    extra = {k: v for k, v in change.items() if k in ("kind", "path")}
    bad = _at(**kw, **extra)
    with pytest.raises(Rejected) as caught:
        reg.ingest(bad, now_s=0.1)
    assert caught.value.reason == "implausible" and why in caught.value.detail
    kept = reg.get("a")
    assert kept is not None and kept.state.seq == 1 and kept.s_m == pytest.approx(40.0, abs=0.1)


def test_a_spoofed_seq_leap_does_not_lock_the_real_vehicle_out() -> None:
    """The probe's attack: a state under a real CAV's id with seq 10^12. It is refused,
    and the real vehicle's next states are still taken."""
    wall = 1_700_000_000.0
    reg = Registry(MAP, wall=lambda: wall)
    reg.ingest(_at("a", 40.0, 8.0, 10, wall), now_s=0.0)
    with pytest.raises(Rejected, match="seq leapt"):
        reg.ingest(_at("a", 41.0, 8.0, 10**12, wall), now_s=0.05)
    reg.ingest(_at("a", 40.8, 8.0, 11, wall), now_s=0.1)
    assert reg.get("a").state.seq == 11  # type: ignore[union-attr]


def test_a_ghost_on_a_real_vehicle_is_refused() -> None:
    wall = 1_700_000_000.0
    reg = Registry(MAP, wall=lambda: wall)
    reg.ingest(_at("real", 40.0, 8.0, 1, wall), now_s=0.0)
    with pytest.raises(Rejected, match="from vehicle real"):
        reg.ingest(_at("ghost", 40.5, 0.0, 1, wall), now_s=0.05)
    reg.ingest(_at("behind", 30.0, 8.0, 1, wall), now_s=0.05)  # 10 m behind: fine
    assert [v.vehicle_id for v in reg.snapshot(now_s=0.1)] == ["behind", "real"]


def test_a_replay_after_the_vehicle_went_quiet_is_still_a_replay() -> None:
    """The probe's replay after 1.6 s of silence: by then the vehicle is stale (and
    later forgotten), so its seq no longer guards it, but the replay is dated at its
    last state and is refused; the vehicle restarting (seq 0, dated now) is taken."""
    wall = [1_700_000_000.0]
    reg = Registry(MAP, wall=lambda: wall[0])
    first = _at("a", 40.0, 8.0, 5, wall[0])
    reg.ingest(first, now_s=0.0)
    wall[0] += 1.6
    with pytest.raises(Rejected, match="after it went quiet") as quiet:
        reg.ingest(first, now_s=1.6)  # stale, still known
    assert quiet.value.reason == "stale_seq"
    assert reg.prune(now_s=1.7) == ["a"]
    with pytest.raises(Rejected, match="a replay"):
        reg.ingest(first.model_copy(update={"seq": 6}), now_s=1.7)  # forgotten; a new seq
    restarted = reg.ingest(_at("a", 60.0, 8.0, 0, wall[0]), now_s=1.8)
    assert restarted.state.seq == 0 and reg.get("a") is restarted
    # the memory of forgotten ids is bounded: four times the tracked cap
    small = Registry(MAP, max_tracked=2, wall=lambda: wall[0])
    for k in range(20):
        small.ingest(_at(f"v{k}", 10.0, 8.0, 1, wall[0]), now_s=float(k))
        small.forget(f"v{k}")
    assert len(small._last_t) == 8


def test_repeated_implausible_states_quarantine_the_id_for_a_while() -> None:
    wall = [1_700_000_000.0]
    reg = Registry(MAP, wall=lambda: wall[0])
    reg.ingest(_at("a", 40.0, 8.0, 1, wall[0]), now_s=0.0)
    reg.ingest(_at("b", 40.0, 8.0, 1, wall[0], path=W_E), now_s=0.0)
    for k in range(5):  # teleports, 0.1 s apart
        with pytest.raises(Rejected, match="implausible"):
            reg.ingest(_at("a", 150.0, 8.0, 2 + k, wall[0]), now_s=0.1 * (k + 1))
    assert set(reg.quarantine(now_s=0.6)) == {"a"}
    with pytest.raises(Rejected) as caught:  # even a plausible state, while it lasts
        reg.ingest(_at("a", 44.0, 8.0, 10, wall[0]), now_s=0.6)
    assert caught.value.reason == "quarantined"
    assert [v.vehicle_id for v in reg.snapshot(now_s=0.6)] == ["b"]  # out of the plan
    later = 0.5 + reg.plausibility.quarantine_s + 0.1
    wall[0] += later
    reg.prune(now_s=later)
    assert reg.quarantine(now_s=later) == {}
    reg.ingest(_at("a", 44.0, 8.0, 11, wall[0]), now_s=later)  # taken back afterwards
    assert reg.get("a").state.seq == 11  # type: ignore[union-attr]


@settings(max_examples=60, deadline=None)
@given(
    v0=st.floats(0.0, 20.0),
    accels=st.lists(st.floats(-7.0, 4.0), min_size=5, max_size=30),
    noise=st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(-0.5, 0.5),
                             st.floats(-0.02, 0.02)), min_size=30, max_size=30),
    late=st.lists(st.booleans(), min_size=30, max_size=30),
    offset=st.floats(-1.5, 1.5),
)  # fmt: skip
def test_a_real_vehicle_at_10_hz_with_sensor_noise_is_never_refused(
    v0: float,
    accels: list[float],
    noise: list[tuple[float, float, float]],
    late: list[bool],
    offset: float,
) -> None:
    """Any drive within a car's limits, sampled at 10 Hz with GNSS-grade noise on
    position (1 m) and speed (0.5 m/s), its clock up to 1.5 s off the RSU's with 20 ms
    of jitter in stamping, and some states held up 80 ms on the way: every state is
    accepted."""
    wall0 = 1_700_000_000.0
    now = [0.0]
    reg = Registry(MAP, wall=lambda: wall0 + now[0])
    s, v = 20.0, v0
    for k, a in enumerate(accels):
        ds, dv, dt_noise = noise[k]
        arrive = 0.1 * k + (0.08 if late[k] else 0.0)
        now[0] = arrive
        t_k = wall0 + offset + 0.1 * k + dt_noise
        st_k = _at("a", s + ds, max(v + dv, 0.0), k + 1, t_k, a=a)
        reg.ingest(st_k, now_s=arrive)
        a_eff = max(a, -v / 0.1)
        s += v * 0.1 + 0.5 * a_eff * 0.01
        v = max(v + a * 0.1, 0.0)
        if s > MAP.paths[S_N].length_m - 5.0:
            break


def test_a_full_registry_keeps_the_vehicles_nearest_the_box() -> None:
    """Four slots, taken by vehicles 60-90 m before the box: a nearer newcomer pushes
    out the farthest (counted), a farther one is refused as capacity, and a stale
    vehicle's slot is free again."""
    reg = Registry(MAP, max_tracked=4)
    box = MAP.paths[S_N].box_entry_s
    for k, gap in enumerate((60.0, 70.0, 80.0, 90.0)):
        reg.ingest(state(f"v{k}", S_N if k % 2 else W_E, box - gap, 8.0, 1), now_s=0.0)
    reg.ingest(state("near", S_N, box - 20.0, 8.0, 1), now_s=0.1)
    assert reg.get("v3") is None and reg.get("near") is not None and reg.evicted == 1
    with pytest.raises(Rejected) as full:
        reg.ingest(state("far", W_E, box - 95.0, 8.0, 1), now_s=0.2)
    assert full.value.reason == "capacity" and full.value.vehicle_id == "far"
    assert len(reg) == 4
    # a known vehicle is never refused for capacity; a stale one makes room
    reg.ingest(state("v0", W_E, box - 59.0, 8.0, 2), now_s=0.3)
    for k in ("v1", "v2", "near"):
        tr = reg.get(k)
        assert tr is not None
        reg.ingest(tr.state.model_copy(update={"seq": 2, "t": tr.state.t + 1.2}), now_s=1.2)
    reg.ingest(state("far", W_E, box - 95.0, 8.0, 1), now_s=1.35)  # v0 went stale at 1.3
    assert reg.get("v0") is None and reg.get("far") is not None and reg.evicted == 1
