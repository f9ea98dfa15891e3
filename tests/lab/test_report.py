"""The one report writer's statistics on hand-made cases: every cell's intervals, and
the paired table of each row against a reference row."""

from __future__ import annotations

import pathlib

import numpy as np

from lab import report
from lab.compare import COMPARISON
from lab.report import cell, document, paired_table, write_report
from lab.stats import mcnemar_exact, wilson
from lab.trial import Trial, TrialResult


def _result(method: str, seed: int, ok: bool, delay: float, pets: tuple[float, ...]) -> TrialResult:
    trial = Trial(method, 0.5, seed)
    return TrialResult(trial, ok, False, ok, delay if ok else float("nan"), pets, 1.0)


def _cases() -> list[TrialResult]:
    """20 cases: the APG clears all, FCFS fails 6 of them and clears none the APG did
    not; FCFS is 1.5 s slower on each case both cleared."""
    out = []
    for s in range(20):
        out.append(_result("apg", s, True, 4.0 + 0.1 * s, (2.0, 0.5)))
        out.append(_result("fcfs", s, s >= 6, 5.5 + 0.1 * s, (0.5, 0.5)))
    return out


def test_every_cell_carries_its_intervals() -> None:
    apg = [r for r in _cases() if r.trial.method == "apg"]
    fcfs = [r for r in _cases() if r.trial.method == "fcfs"]
    c = cell(fcfs)
    assert c["success"] == 14 / 20 and c["success_ci"] == list(wilson(14, 20))
    assert c["collision_ci"] == list(wilson(0, 20))
    assert c["delay_ci_s"][0] <= c["delay_s"] <= c["delay_ci_s"][1]
    assert c["high_risk_pet"] == 1.0 and c["high_risk_pet_ci"] == [1.0, 1.0]
    assert cell(apg)["high_risk_pet"] == 0.5


def test_the_paired_table_tests_each_row_against_the_reference(tmp_path: pathlib.Path) -> None:
    results = _cases()
    doc = document(COMPARISON, results, [("apg",), ("fcfs",)], (0.5,), trials=20, seed=0)
    lines = paired_table(COMPARISON, doc, ("apg",))
    assert len(lines) == 3  # head, rule, FCFS
    row = [c.strip() for c in lines[2].strip("|").split("|")]
    assert row[0] == "FCFS" and row[1].startswith("20/20") and row[2].startswith("14/20")
    assert row[3] == f"{mcnemar_exact(6, 0):.3g}"  # 6 discordant pairs, all one way: 0.0312
    assert row[4].startswith("+1.50 [+1.50, +1.50]")
    assert float(row[5]) < 0.001  # 14 pairs, every one 1.5 s slower
    assert paired_table(COMPARISON, doc, ("mapf",)) == []  # no such row
    write_report(COMPARISON, doc, tmp_path)
    head = (tmp_path / "results.csv").read_text().splitlines()[0].split(",")
    bounds = ("success_ci", "collision_ci", "delay_ci_s", "high_risk_pet_ci")
    assert head[-8:] == [f"{k}_{e}" for k in bounds for e in ("low", "high")]
    text = (tmp_path / "results.md").read_text()
    assert "Each method against the APG on the same cases" in text
    assert "70.0% [48.1, 85.5]" in text  # FCFS's success with its Wilson interval
    assert np.isclose(wilson(14, 20)[0], 0.481, atol=5e-4)


def test_a_report_names_the_commit_it_was_run_from(tmp_path: pathlib.Path) -> None:
    src = report.source()
    assert src is not None, "the tests run from a git checkout"
    assert len(src["commit"]) == 40 and int(src["commit"], 16) >= 0
    said = report.took({"elapsed_s": 90.0, "workers": 2, "source": src})
    assert f"from commit {src['commit'][:10]}" in said and said.startswith(" Took 1.5 min")
    assert report.took({"elapsed_s": 90.0, "workers": 2}) == " Took 1.5 min on 2 worker processes."
