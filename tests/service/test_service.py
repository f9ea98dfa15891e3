"""The RSU's logic on the in-memory bus: registry, ticker, fallbacks, rejects."""

from __future__ import annotations

import asyncio
import json
import time

import numpy as np
import pytest

from clients.wire import state_message
from service import messages as msg
from service.api import Rsu
from service.bus.memory import MemoryBus, MemoryHub, MemoryLink
from service.config import Settings
from service.errors import Rejected
from service.registry import Registry
from solver.fallback import stop_before_next_zone
from solver.geometry import default_map
from solver.planning import METHODS
from tests.helpers import LatePlanner, SlowPlanner

MAP = default_map()
S_N = MAP.route_index("S", "N")
W_E = MAP.route_index("W", "E")


def state(vid: str, path: int, s: float, v: float, seq: int, kind: str = "cav") -> msg.VehicleState:
    return state_message(MAP, vid, kind, path, s, v, 0.0, seq)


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
    assert snap.s_m == pytest.approx(51.8, abs=1e-6) and snap.v_mps == 8.0
    # stale: out of the snapshot, then forgotten; a restarted sender (seq 0) is taken back
    assert reg.snapshot(now_s=11.2) == [] and reg.prune(now_s=11.2) == ["a"]
    reg.ingest(state("a", S_N, 60.0, 8.0, seq=0), now_s=11.3)
    assert len(reg) == 1


def test_a_pose_off_every_route_of_its_intent_is_rejected() -> None:
    reg = Registry(MAP)
    good = state("b", S_N, 50.0, 8.0, seq=1)
    far = good.model_copy(update={"x": good.x + 20.0})
    with pytest.raises(Rejected) as exc:
        reg.ingest(far, now_s=0.0)
    assert exc.value.reason == "off_map" and "from every route S->N" in exc.value.detail


def test_vehicles_outside_the_cooperation_zone_stay_out_of_the_plan() -> None:
    reg = Registry(MAP)
    path = MAP.paths[S_N]
    reach = MAP.cooperation_radius_m - MAP.box_half_m
    reg.ingest(state("far", S_N, path.box_entry_s - reach - 1.0, 8.0, 1), now_s=0.0)
    reg.ingest(state("gone", S_N, path.box_exit_s + reach + 1.0, 8.0, 1), now_s=0.0)
    reg.ingest(state("in", W_E, 60.0, 8.0, 1), now_s=0.0)
    assert [v.vehicle_id for v in reg.snapshot(now_s=0.0)] == ["in"]
    assert reg.get("gone") is not None and reg.get("gone").exited  # type: ignore[union-attr]


def test_the_fallback_stops_before_the_next_zone_unless_committed() -> None:
    fb = stop_before_next_zone(MAP, [S_N, W_E], [50.0, 50.0], [8.0, 8.0])
    assert not fb.committed.any() and np.all(fb.accel < 0)
    # braking at that rate from 8 m/s stops exactly at the stop point
    stop_at = 50.0 + 8.0**2 / (2 * -fb.accel[0])
    assert stop_at == pytest.approx(fb.stop_at_m[0])
    # 2 m before its zone at 10 m/s it cannot stop with 6 m/s^2: it goes on
    near = fb.stop_at_m[0] + 0.5 - 2.0
    fb2 = stop_before_next_zone(MAP, [S_N, W_E], [near, 50.0], [10.0, 8.0])
    assert fb2.committed[0] and fb2.accel[0] == 0.0 and not fb2.committed[1]


def crossing_pair_advisories(rsu: Rsu, hub: MemoryHub, wanted: int) -> list[msg.Advisory]:
    """Two crossing CAVs report at 10 Hz until ``wanted`` advisories to one have come."""
    got: list[msg.Advisory] = []

    async def body(link: MemoryLink) -> None:
        await link.subscribe_advisories(
            "a", lambda raw: got.append(msg.Advisory.model_validate_json(raw))
        )
        for seq in range(1, 40):
            await link.publish_state("a", msg.encode(state("a", S_N, 40 + 0.8 * seq, 8, seq)))
            await link.publish_state("b", msg.encode(state("b", W_E, 38 + 0.8 * seq, 8, seq)))
            await asyncio.sleep(0.1)
            if len(got) >= wanted:
                break

    run_rsu(rsu, hub, body)
    return got


def run_rsu(rsu: Rsu, hub: MemoryHub, body) -> None:  # type: ignore[no-untyped-def]
    rsu.solver.prepare()  # start and warm the solver first, as `apg rsu` does

    async def main() -> None:
        stop = asyncio.Event()
        await rsu.bus.start(rsu.on_state)
        task = asyncio.create_task(rsu.run(stop))
        link = MemoryLink(hub, rsu.settings.rsu_id)
        await link.start()
        try:
            await body(link)
        finally:
            stop.set()
            await task
            await rsu.bus.close()
            await link.close()
            rsu.ticker.close()

    asyncio.run(main())


def settings(**kw: object) -> Settings:
    kw.setdefault("zenoh", {"enabled": False})
    kw.setdefault("redis", {"url": "redis://unused"})
    return Settings(rsu_id="t1", **kw)  # type: ignore[arg-type]


async def wait_for(cond, timeout_s: float = 5.0) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met within the deadline")
        await asyncio.sleep(0.01)


def test_states_in_advisories_out_and_bad_messages_counted_on_the_tick() -> None:
    hub = MemoryHub()
    rsu = Rsu(settings(), MemoryBus(hub, "t1"))
    got: dict[str, list[msg.Advisory]] = {"a": [], "b": []}

    async def body(link: MemoryLink) -> None:
        for vid in got:
            await link.subscribe_advisories(
                vid, lambda raw, vid=vid: got[vid].append(msg.Advisory.model_validate_json(raw))
            )
        seq = 0
        bad = [
            b"{not json",
            json.dumps({**state("x", S_N, 40, 8, 1).model_dump(), "v": float("nan")}).encode(),
            json.dumps({**state("x", S_N, 40, 8, 1).model_dump(), "entry": "Q"}).encode(),
            b"{" + b" " * 9000 + b"}",
        ]
        while len(got["a"]) < 5 or len(got["b"]) < 5:
            seq += 1
            t = 0.1 * seq
            await link.publish_state("a", msg.encode(state("a", S_N, 40 + 8 * t, 8, seq)))
            await link.publish_state("b", msg.encode(state("b", W_E, 38 + 8 * t, 8, seq)))
            await link.publish_state("a", msg.encode(state("a", S_N, 40, 8, 1)))  # replay
            await link.publish_state("x", bad[seq % len(bad)])
            await asyncio.sleep(0.1)
            assert seq < 50, "no advisories after 5 s"

    run_rsu(rsu, hub, body)
    modes = [a.mode for a in got["a"] + got["b"]]
    assert all(a.rsu_id == "t1" for a in got["a"] + got["b"])
    assert modes.count("optimal") == len(modes), modes
    assert {"malformed_json", "invalid", "oversized", "stale_seq"} <= set(rsu.rejects)
    assert rsu.ticker.stats.ticks >= 5 and rsu.ticker.stats.overruns == 0
    plan = rsu.ticker.current
    assert plan is not None and {a.vehicle_id for a in plan.advisories} == {"a", "b"}


def test_a_planner_over_its_budget_yields_fallback_advisories() -> None:
    hub = MemoryHub()
    rsu = Rsu(
        settings(tick={"solve_budget_ms": 30.0}),
        MemoryBus(hub, "t1"),
        planner=SlowPlanner(MAP, 0.06),
    )
    got = crossing_pair_advisories(rsu, hub, wanted=6)
    assert got and all(a.mode == "fallback" for a in got)
    assert all(a.acceleration < 0 for a in got)  # braking before the zone
    assert rsu.ticker.stats.overruns >= len(got) - 1
    text = rsu.metrics.render().decode()
    assert "apg_overruns_total" in text and 'apg_fallback_ticks_total{cause="overrun"}' in text


def test_the_planner_gets_a_deadline_and_the_margin_learns_its_lateness() -> None:
    """A planner that comes back 60 ms after its deadline (a 200 ms budget at 4 Hz, so
    the least margin is a fifth of it, 40 ms): the first plan misses the budget, then
    the margin grows past the lateness seen and the plans come in time again."""
    hub = MemoryHub()
    planner = LatePlanner(MAP, late_s=0.06)
    rsu = Rsu(
        settings(tick={"hz": 4.0, "solve_budget_ms": 200.0}), MemoryBus(hub, "t1"), planner=planner
    )
    got = crossing_pair_advisories(rsu, hub, wanted=6)
    assert all(d is not None for d in planner.deadlines)
    assert rsu.ticker.return_margin_s == pytest.approx(0.04)
    assert 0.06 < rsu.ticker.margin_s <= 0.1  # learnt, and never more than half the budget
    assert rsu.ticker.stats.overruns <= 2  # the first plan (and the tick it kept busy)
    assert got[-1].mode == "optimal" and sum(a.mode == "optimal" for a in got) >= 3


def test_openapi_describes_every_endpoint_and_the_websocket() -> None:
    from service.api import create_app

    app = create_app(settings(), MemoryBus(MemoryHub(), "t1"), imap=MAP)
    doc = app.openapi()
    paths = set(doc["paths"])
    assert paths >= {"/v1/health", "/v1/intersection", "/v1/vehicles", "/v1/vehicles/{vehicle_id}",
                     "/v1/plan", "/v1/plan/history", "/v1/states", "/metrics"}  # fmt: skip
    assert "VehicleState" in doc["components"]["schemas"] and "Plan" in doc["components"]["schemas"]
    assert (
        "/v1/ws" in doc["info"]["description"] and "apg/t1/advisory/" in doc["info"]["description"]
    )
    post = doc["paths"]["/v1/states"]["post"]
    assert {"200", "413", "422"} <= set(post["responses"])


@pytest.mark.parametrize("name", [m for m in METHODS if m != "apg"])
def test_the_rsu_runs_a_baseline_planner_in_its_worker_process(name: str) -> None:
    """`apg rsu --planner NAME`: the worker process builds the baseline by name."""
    hub = MemoryHub()
    rsu = Rsu(settings(planner=name), MemoryBus(hub, "t1"))
    got = crossing_pair_advisories(rsu, hub, wanted=4)
    assert len(got) >= 4 and all(a.mode == "optimal" for a in got)
    assert rsu.ticker.stats.overruns == 0
