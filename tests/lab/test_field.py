"""The runs of the paper's field-test scenarios (:mod:`lab.field`): a run's timeline
and the compliance sweep are what the traces show, and the figures and documents are
written (the files themselves: tests/clients/test_field_scenarios.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from clients.scenario import load_scenario
from lab.field import (
    FieldCase,
    cells,
    field,
    outcome,
    run_case,
    timeline,
    with_compliance,
    write_field,
)
from solver.geometry import default_map

MAP = default_map()
SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
DEADLOCK = SCENARIOS / "field_deadlock.json"
MIXED = SCENARIOS / "field_mixed.json"


def _ids(path: Path) -> dict[str, int]:
    return {v.vehicle_id: k for k, v in enumerate(load_scenario(MAP, path).vehicles)}


def test_without_an_rsu_the_cavs_of_the_deadlock_case_stand_still() -> None:
    """The paper's picture of the commercial baseline: the human leaves, the two CAVs
    stand in the intersection (here: their own fallback, stop before the next zone)."""
    run = run_case(FieldCase(load_scenario(MAP, DEADLOCK), "none", 0))
    t, res = timeline(run), run.replay.result
    assert not t["cleared"] and not t["collided"]
    out = {v["vehicle_id"]: v["box_exit_s"] for v in t["vehicles"]}
    assert out["CAV1"] is None and out["CAV2"] is None and out["HDV"] is not None
    assert np.all(res.v_mps[-1, :2] < 0.1)  # standing when the 40 s are up
    hdv = t["vehicles"][2]
    assert hdv["stop_line_s"] < hdv["box_entry_s"] < hdv["box_exit_s"]


def test_a_timeline_is_the_traces_read_at_the_lines() -> None:
    run = run_case(FieldCase(load_scenario(MAP, MIXED), "apg", 0, 1.0))
    t, res = timeline(run), run.replay.result
    entries = {v["vehicle_id"]: v["box_entry_s"] for v in t["vehicles"]}
    assert [entries[vid] for vid in t["order"]] == sorted(entries[vid] for vid in t["order"])
    for k, v in enumerate(t["vehicles"]):
        path = MAP.paths[run.replay.scenario.vehicles[k].path_index]
        if v["box_entry_s"] is None:
            continue
        step = int(np.argmax(res.s_m[:, k] >= path.box_entry_s))  # the first step in it
        assert res.times[step - 1] - 1e-3 <= v["box_entry_s"] <= res.times[step] + 1e-3
    assert run.follows == {"C-HDV": True}  # compliance 1: it follows
    assert next(v for v in t["vehicles"] if v["vehicle_id"] == "C-HDV")["follows"] is True


def test_with_compliance_sets_every_connected_human_and_only_them() -> None:
    sc = load_scenario(MAP, MIXED)
    assert with_compliance(sc, None) is sc
    set_ = with_compliance(sc, 0.25)
    assert [v.compliance for v in set_.vehicles] == [
        0.25 if v.kind == "chdv" else None for v in sc.vehicles
    ]


def test_cells_count_their_runs() -> None:
    sc = load_scenario(MAP, MIXED)
    outs = [outcome(run_case(FieldCase(sc, "fcfs", s, p))) for p in (0.0, 1.0) for s in (0, 1)]
    got = cells(outs)
    assert [(c["planner"], c["compliance"], c["runs"]) for c in got] == [
        ("fcfs", 0.0, 2),
        ("fcfs", 1.0, 2),
    ]
    for c in got:
        mine = [o for o in outs if o["compliance"] == c["compliance"]]
        assert c["success"] == np.mean([o["success"] for o in mine])
        assert c["followed"] == c["compliance"]  # 0: nobody follows, 1: everybody
        assert c["success_ci95"][0] <= c["success"] <= c["success_ci95"][1]
        assert c["success"] + c["collision"] + c["stall"] == pytest.approx(1.0)


def test_a_small_sweep_writes_its_figures_and_documents(tmp_path: Path) -> None:
    sc = load_scenario(MAP, MIXED)
    doc, runs = field(sc, ["apg"], seeds=1, compliances=[0.0, 1.0], name="mixed")
    written = write_field(doc, runs, tmp_path)
    names = sorted(p.name for p in written)
    assert names == ["apg.png", "compliance.png", "field.json", "results.md"]
    for p in written:
        assert p.stat().st_size > 0
    back = json.loads((tmp_path / "field.json").read_text())
    assert back["compliances"] == [0.0, 1.0] and back["seeds"] == [0]
    assert [c["compliance"] for c in back["cells"]] == [0.0, 1.0]
    order = back["runs"]["apg"]["order"]
    assert sorted(order + back["runs"]["apg"]["never_entered"]) == sorted(_ids(MIXED))
    assert "| apg | 1 |" in (tmp_path / "results.md").read_text()


def test_a_scenario_without_connected_humans_sweeps_no_compliance(tmp_path: Path) -> None:
    doc, runs = field(load_scenario(MAP, DEADLOCK), ["none"], seeds=2, compliances=[0.0, 1.0])
    assert doc["compliances"] is None and [c["compliance"] for c in doc["cells"]] == [None]
    written = write_field(doc, runs, tmp_path)
    assert sorted(p.name for p in written) == ["field.json", "none.png", "results.md"]


def test_unknown_planners_and_bad_sweeps_are_refused() -> None:
    sc = load_scenario(MAP, MIXED)
    with pytest.raises(ValueError, match="planners"):
        field(sc, ["nope"], seeds=1)
    with pytest.raises(ValueError, match="seeds"):
        field(sc, ["apg"], seeds=0)
    with pytest.raises(ValueError, match="compliances"):
        field(sc, ["apg"], seeds=1, compliances=[1.5])


def test_the_humans_drive_by_the_population_asked_for_with_the_files_types() -> None:
    """--humans paper: the same file, its humans playing the game alone (no right-of-way
    layer); their types stay the file's."""
    scenario = load_scenario(MAP, MIXED)
    doc, runs = field(scenario, ["none"], seeds=1, compliances=[1.0], humans="paper")
    assert doc["humans"] == "paper" and runs[0].case.humans == "paper"
    lawful = run_case(FieldCase(scenario, "none", 0))
    paper = runs[0]
    assert [v.driver_type for v in paper.replay.scenario.vehicles] == [
        v.driver_type for v in scenario.vehicles]  # fmt: skip
    # the rules differ, so the humans' trajectories do
    assert not np.array_equal(paper.replay.result.s_m, lawful.replay.result.s_m)
    with pytest.raises(ValueError, match="unknown human population"):
        FieldCase(scenario, "none", 0, humans="reckless")
