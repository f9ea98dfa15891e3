"""One RSU on the in-memory bus: states in, advisories out, bad messages counted on the
tick, every figure on its one metrics object."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Callable
from typing import Any

from service import messages as msg
from service.bus.memory import MemoryLink
from service.rsu import Rsu
from tests.service.conftest import S_N, W_E, run_rsu, state

MemoryRsu = Callable[..., tuple[Rsu, Any]]


def test_states_in_advisories_out_and_bad_messages_counted_on_the_tick(
    memory_rsu: MemoryRsu,
) -> None:
    rsu, hub = memory_rsu()
    got: dict[str, list[msg.Advisory]] = {"a": [], "b": []}

    rounds = [0]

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
            await asyncio.sleep(0.1)  # the vehicles' own 10 Hz
            assert seq < 50, "no advisories after 5 s"
        rounds[0] = seq

    run_rsu(rsu, hub, body)
    modes = [a.mode for a in got["a"] + got["b"]]
    assert all(a.rsu_id == "t1" for a in got["a"] + got["b"])
    assert modes.count("optimal") == len(modes), modes
    m = rsu.metrics
    assert {"malformed_json", "invalid", "oversized", "stale_seq"} <= set(m.reject_counts())
    # every good state taken (the last round's perhaps not yet when the RSU stopped)
    assert m.ticks >= 5 and m.overruns == 0 and m.states_accepted >= 2 * (rounds[0] - 1)
    assert m.bus_total().states_received >= m.states_accepted and m.advisories["optimal"] >= 10
    plan = rsu.ticker.current
    assert plan is not None and {a.vehicle_id for a in plan.advisories} == {"a", "b"}


def test_the_message_size_limit_is_the_setting(memory_rsu: MemoryRsu) -> None:
    rsu, _ = memory_rsu(max_message_bytes=2048)
    padded = json.dumps({**state("a", S_N, 50, 8, 1).model_dump(), "pad": " " * 2500})
    rsu.on_state(padded.encode())
    assert rsu.metrics.rejects == {"oversized": 1}
    rsu.on_state(msg.encode(state("a", S_N, 50, 8, 1)))
    assert rsu.metrics.states_accepted == 1 and rsu.registry.get("a") is not None


def test_the_registry_takes_its_tolerances_from_the_settings(memory_rsu: MemoryRsu) -> None:
    rsu, _ = memory_rsu(
        registry={"stale_after_s": 0.3, "max_lateral_m": 2.0, "max_heading_error_deg": 30.0}
    )
    assert rsu.registry.stale_after_s == 0.3 and rsu.registry.max_lateral_m == 2.0
    off = state("a", S_N, 50, 8, 1)
    rsu.on_state(msg.encode(off.model_copy(update={"x": off.x + 3.0})))
    rsu.on_state(msg.encode(off.model_copy(update={"heading": off.heading + 1.0, "seq": 2})))
    assert rsu.metrics.rejects == {"off_map": 2}


def test_a_state_under_another_vehicles_id_than_its_key_is_refused(memory_rsu: MemoryRsu) -> None:
    """A publisher on vehicle a's key sending b's state (the probe's spoof): refused as
    wrong_sender, and b untouched; a transport that vouches for nobody (None) is let
    through to the other checks."""
    rsu, _ = memory_rsu()
    rsu.on_state(msg.encode(state("b", S_N, 50, 8, 1)), "a")
    assert rsu.metrics.rejects == {"wrong_sender": 1} and rsu.registry.get("b") is None
    rsu.on_state(msg.encode(state("b", S_N, 50, 8, 1)), "b")
    rsu.on_state(msg.encode(state("c", W_E, 50, 8, 1)), None)
    assert rsu.metrics.states_accepted == 2


def test_a_flooding_id_is_held_to_its_rate(memory_rsu: MemoryRsu) -> None:
    """500 states of one id at once: the burst is taken, the rest refused as
    rate_limited; another vehicle at the same moment is not affected."""
    rsu, _ = memory_rsu(registry={"max_rate_hz": 20.0})
    # at once: the clocks stand still (on a loaded machine the loop can stall for more
    # than the registry's 1 s of freshness, and a state after it is refused as stale)
    for part in (rsu.limits, rsu.registry):
        stopped = part.clock()
        part.clock = lambda stopped=stopped: stopped
    first = state("a", S_N, 50, 8, 1)
    for seq in range(1, 501):
        rsu.on_state(msg.encode(first.model_copy(update={"seq": seq})))
    limited = rsu.metrics.rejects.get("rate_limited", 0)
    assert rsu.metrics.states_accepted + limited == 500
    assert rsu.metrics.states_accepted == 20  # the burst
    rsu.on_state(msg.encode(state("b", W_E, 50, 8, 1)))
    assert rsu.registry.get("b") is not None


def test_a_vehicle_whose_transport_saw_it_go_leaves_at_once(memory_rsu: MemoryRsu) -> None:
    rsu, _ = memory_rsu()
    rsu.on_state(msg.encode(state("a", S_N, 50, 8, 1)), "a")
    rsu.on_gone("a")
    rsu.on_gone("never-seen")  # nothing to drop, nothing counted
    assert rsu.registry.get("a") is None and rsu.metrics.vehicles_gone == 1


def test_the_per_sender_warnings_are_forgotten_after_their_interval(
    memory_rsu: MemoryRsu,
) -> None:
    """10,000 distinct ids rejected leave no 10,000 entries behind once their log
    interval has passed (the fuzz benchmark's ghosts)."""
    rsu, _ = memory_rsu(log_interval_s=0.05)
    for k in range(10_000):
        rsu.on_state(msg.encode(state(f"g{k}", S_N, 50, 8, 1).model_copy(update={"t": 1.0})))
    assert rsu.metrics.rejects == {"implausible": 10_000} and len(rsu._warned) == 10_000
    time.sleep(0.06)
    rsu._forget_warnings()
    assert rsu._warned == {}
