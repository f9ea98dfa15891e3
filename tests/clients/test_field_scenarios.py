"""The paper's field-test scenarios (``scenarios/field_*.json``): they load, and they
have what the paper's two tests had (section 5.4)."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import pytest

from clients.scenario import load_scenario
from solver.geometry import default_map

MAP = default_map()
SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
DEADLOCK = SCENARIOS / "field_deadlock.json"
MIXED = SCENARIOS / "field_mixed.json"


def _conflict(a: int, b: int) -> bool:
    return len(MAP.conflicts.zones_for(a, b)) > 0


@pytest.mark.parametrize("path", [DEADLOCK, MIXED])
def test_the_files_load_and_say_what_they_chose(path: Path) -> None:
    sc = load_scenario(MAP, path)
    assert sc.vehicles and sc.seed == 0
    doc = json.loads(path.read_text())
    text = " ".join(doc["description"])
    assert "paper gives no coordinates" in text and "What we chose" in text
    for v in sc.vehicles:  # inside the cooperation zone, before the stop line
        line = MAP.paths[v.path_index].stop_line_s
        assert MAP.cooperation_zone_m(v.path_index)[0] <= v.s_m < line and v.v_mps > 0


def test_the_deadlock_case_is_two_cavs_and_a_human_arriving_together() -> None:
    sc = load_scenario(MAP, DEADLOCK)
    assert sorted(v.kind for v in sc.vehicles) == ["cav", "cav", "hdv"]
    arrival = [(MAP.paths[v.path_index].stop_line_s - v.s_m) / v.v_mps for v in sc.vehicles]
    assert max(arrival) - min(arrival) <= 1.0  # at their initial speeds, within a second
    # every pair crosses: whoever waits for whom, each waits for someone
    for a, b in itertools.combinations(sc.vehicles, 2):
        assert _conflict(a.path_index, b.path_index), (a.vehicle_id, b.vehicle_id)


def test_the_mixed_case_has_the_papers_mix_and_crossings() -> None:
    sc = load_scenario(MAP, MIXED)
    kinds = [v.kind for v in sc.vehicles]
    assert kinds.count("cav") == 2 and kinds.count("hdv") == 3 and kinds.count("chdv") == 1
    humans = [v.driver_type for v in sc.vehicles if v.kind == "hdv"]
    assert humans.count("aggressive") == 1
    ids = {v.vehicle_id: v for v in sc.vehicles}
    assert ids["V-HDV3"].driver_type == "aggressive" and ids["C-HDV"].compliance == 0.7
    # CAV2 passes conflict points with V-HDV3 (which it yields to), CAV1 and the C-HDV
    for other in ("V-HDV3", "CAV1", "C-HDV"):
        assert _conflict(ids["CAV2"].path_index, ids[other].path_index), other
