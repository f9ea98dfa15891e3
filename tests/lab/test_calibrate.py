"""The calibration of the human populations: all-human traffic, no RSU, its figures
with their intervals, and its cases.csv replays through ``apg experiment verify``."""

from __future__ import annotations

import json
import pathlib

from lab.calibrate import CALIBRATION, calibrate, summary
from lab.report import write_report
from lab.trial import NO_RSU
from lab.verify import verify


def test_a_calibration_runs_each_population_with_no_rsu_and_replays(tmp_path: pathlib.Path) -> None:
    doc = calibrate(("lawful", "paper"), trials=2, seed=3)
    assert [r["humans"] for r in doc["populations"]] == ["lawful", "paper"]
    assert all(c.trial.method == NO_RSU and c.trial.penetration == 0.0 for c in doc["cases"])
    for row in doc["populations"]:
        f = row["figures"]
        mine = [c for c in doc["cases"] if c.trial.humans == row["humans"]]
        assert f == summary(mine) and f["cases"] == 2
        assert f["collision_ci"][0] <= f["collision"] <= f["collision_ci"][1]
        assert f["collision"] == sum(c.collided for c in mine) / 2
        assert row["population"]["name"] == row["humans"]
    assert doc["populations"][1]["population"]["rule"] == "game"
    written = write_report(CALIBRATION, doc, tmp_path)
    assert {p.name for p in written} >= {"results.md", "cases.csv", "calibration.png"}
    assert "Set against" in (tmp_path / "results.md").read_text()
    assert json.loads((tmp_path / "results.json").read_text())["populations"][0]["figures"]
    checked = verify(tmp_path / "cases.csv", rows=2, seed=0)
    assert checked["experiment"] == "calibrate" and checked["reproduced"] == 2
