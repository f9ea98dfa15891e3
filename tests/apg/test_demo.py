"""``apg demo --scenario FILE``: the file's vehicles, and the sampler without it (the
demo itself runs end to end in tests/apg/test_vehicles.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from apg.cli import parser
from apg.vehicles import scenario_of

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def test_apg_demo_takes_a_scenario_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = parser().parse_args(["demo", "--scenario", str(SCENARIOS / "field_deadlock.json")])
    _, scenario = scenario_of(args)
    assert [v.vehicle_id for v in scenario.vehicles] == ["CAV1", "CAV2", "HDV"]
    plain = parser().parse_args(["demo"])  # without the flag: the sampler's case, as before
    assert plain.scenario is None and len(scenario_of(plain)[1].vehicles) == plain.vehicles
    # a file that does not load is refused before any RSU starts
    missing = str(tmp_path / "missing.json")
    args = parser().parse_args(["demo", "--scenario", missing, "--out", str(tmp_path / "o")])
    assert args.run(args) == 2
    assert "scenario file" in capsys.readouterr().err and not (tmp_path / "o").exists()
