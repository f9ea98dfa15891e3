"""``apg rsu --record``: every tick as a frame of JSON lines (service/recorder.py), on
the in-memory bus: the header holds the map, each frame the plan and the vehicles as
the API gives them, and the file stops at its size limit while the RSU goes on."""

from __future__ import annotations

import asyncio
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from service import messages as msg
from service.bus.memory import MemoryLink
from service.rsu import Rsu
from solver.apg import APGPlanner
from tests.service.conftest import MAP, S_N, W_E, run_rsu, state

MemoryRsu = Callable[..., tuple[Rsu, Any]]


def drive(rsu: Rsu, hub: Any, rounds: int) -> None:
    async def body(link: MemoryLink) -> None:
        for seq in range(1, rounds + 1):
            t = 0.1 * seq
            await link.publish_state("a", msg.encode(state("a", S_N, 40 + 8 * t, 8, seq)))
            await link.publish_state("h", msg.encode(state("h", W_E, 38 + 8 * t, 8, seq, "hdv")))
            await asyncio.sleep(0.1)

    run_rsu(rsu, hub, body)


def test_every_tick_is_a_frame_with_the_plan_and_the_vehicles(
    memory_rsu: MemoryRsu, tmp_path: Path
) -> None:
    path = tmp_path / "run.jsonl"
    rsu, hub = memory_rsu(thread_planner=APGPlanner(MAP), record=str(path))
    drive(rsu, hub, 15)
    header, *frames = [json.loads(line) for line in path.read_text().splitlines()]
    assert header["format"] == "apg-recording/1" and header["rsu_id"] == "t1"
    assert header["intersection"] == json.loads(json.dumps(MAP.to_dict()))
    assert len(frames) >= 10 and rsu.recorder is not None and rsu.recorder.frames == len(frames)
    ticks = [f["plan"]["tick"] for f in frames]
    assert ticks == sorted(ticks) and len(set(ticks)) == len(ticks)
    last = frames[-1]
    assert {v["vehicle_id"] for v in last["vehicles"]} == {"a", "h"}
    a = next(v for v in last["vehicles"] if v["vehicle_id"] == "a")
    assert a["path_index"] == S_N and a["kind"] == "cav" and a["state"]["seq"] >= 10
    assert [adv["vehicle_id"] for adv in last["plan"]["advisories"]] == ["a"]
    assert last["t"] == last["plan"]["t"]
    msg.Plan.model_validate(last["plan"])  # the plan as the API's schema has it


def test_a_full_recording_stops_growing_and_the_rsu_goes_on(
    memory_rsu: MemoryRsu, tmp_path: Path
) -> None:
    path = tmp_path / "run.jsonl"
    rsu, hub = memory_rsu(thread_planner=APGPlanner(MAP), record=str(path), record_max_mb=0.06)
    drive(rsu, hub, 20)
    assert rsu.recorder is not None and rsu.recorder.full
    assert path.stat().st_size <= 60_000 and rsu.recorder.frames >= 1  # the map is 33 kB
    assert rsu.metrics.ticks > rsu.recorder.frames  # the ticks went on
    assert len(path.read_text().splitlines()) == rsu.recorder.frames + 1
