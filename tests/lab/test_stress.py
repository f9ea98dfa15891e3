"""The stress study on a tiny run: its cells, its documents, its files, its command."""

from __future__ import annotations

import json
import pathlib

import pytest

from apg.cli import main
from lab.ablation import CONFIGS
from lab.stress import CELLS, stress, stress_markdown, write_stress
from lab.verify import verify


def test_every_cell_names_valid_conditions() -> None:
    assert CELLS["base"].header() == {"humans": "lawful", "sensing": "perfect",
                                      "cavs": "guarded", "demand": "8", "follow": "fixed",
                                      "sim": "builtin"}  # fmt: skip
    assert CELLS["paper-field-rsu-only"].cavs == "rsu-only"
    assert CELLS["paper-field-rsu-only-rss"].follow == "rss"
    assert CELLS["dense-24-field"].demand == "24" and CELLS["flow-600-field"].demand == "600vph"
    with pytest.raises(ValueError, match="unknown stress cells"):
        stress(["nowhere"], 1, 0)


def test_a_tiny_study_writes_each_cell_and_the_summary(tmp_path: pathlib.Path) -> None:
    doc = stress(["paper"], trials=1, seed=3, rates=(1.0,))  # one cell: a loop over cells
    assert list(doc["cells"]) == ["paper"]
    for name, d in doc["cells"].items():
        assert d["cell"] == name and d["humans"] == CELLS[name].humans
        assert len(d["cases"]) == len(CONFIGS)  # 4 configurations x 1 rate x 1 case
        assert {r.trial.humans for r in d["cases"]} == {CELLS[name].humans}
    text = stress_markdown(doc)
    assert "| paper | 100% |" in text and "## paper" in text and "Human population: paper" in text
    files = write_stress(doc, tmp_path)
    assert (tmp_path / "failures.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "paper" / "cases.csv") in files
    recorded = json.loads((tmp_path / "paper" / "results.json").read_text())
    assert recorded["humans"] == "paper" and recorded["cell"] == "paper"
    # a cell's rows replay under the cell's own conditions (read from its results.json)
    checked = verify(tmp_path / "paper" / "cases.csv", rows=1, seed=0)
    assert checked["reproduced"] == 1


def test_the_command_refuses_an_unknown_cell(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["experiment", "stress", "--cells", "base,moon", "--trials", "1"]) == 2
    assert "unknown moon" in capsys.readouterr().err
