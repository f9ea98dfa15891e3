"""``apg field`` on a small run, and what it refuses."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from apg.cli import main, parser
from tests.apg.test_vehicles import png_size

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def test_apg_field_writes_its_figures_and_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "mixed"
    mixed = str(SCENARIOS / "field_mixed.json")
    # the command, with a planner that costs little (tests/lab/test_field.py runs the APG)
    argv = ["field", "--scenario", mixed, "--planner", "fcfs", "--seeds", "1",
            "--compliance", "0,1", "--out", str(out), "--json"]  # fmt: skip
    assert main(argv) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["name"] == "field_mixed.json" and doc["planners"] == ["fcfs"]
    assert [(c["compliance"], c["runs"]) for c in doc["cells"]] == [(0.0, 1), (1.0, 1)]
    assert "--compliance 0,1" in doc["command"]
    for png in ("fcfs.png", "compliance.png"):
        width, height = png_size(out / png)
        assert width > 400 and height > 300
    assert json.loads((out / "field.json").read_text())["runs"]["fcfs"]["vehicles"]
    assert (out / "results.md").read_text().startswith("# field_mixed.json")


def test_apg_field_refuses_a_bad_file_and_a_bad_planner(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"vehicles": [{"vehicle_id": "x", "entry": "S", "exit": "Q", '
                   '"distance_m": 40, "v_mps": 8}]}')  # fmt: skip
    assert main(["field", "--scenario", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "scenario file" in capsys.readouterr().err
    good = str(SCENARIOS / "field_deadlock.json")
    assert main(["field", "--scenario", good, "--planner", "nope", "--out", str(tmp_path)]) == 2
    assert "planners must be" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parser().parse_args(["field", "--scenario", good, "--compliance", "2", "--out", "o"])
