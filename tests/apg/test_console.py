"""The console helpers: progress where no bar can be drawn."""

from __future__ import annotations

import re

import pytest

from apg.console import progress


def test_progress_without_a_terminal_prints_a_line_at_each_tenth(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with progress("cases", 40) as advance:  # pytest's capture is no terminal
        for _ in range(40):
            advance()
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert out == "" and len(lines) == 10
    assert re.fullmatch(r"cases: 4/40 \(10 %\), \d+\.\d min, about \d+\.\d min left", lines[0])
    assert lines[-1].startswith("cases: 40/40 (100 %)")
