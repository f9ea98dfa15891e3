"""The README's two commands exist and the demo's command runs."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from service.cli import main

ROOT = Path(__file__).resolve().parent.parent


def test_readme_first_screen_names_the_two_commands() -> None:
    first_screen = "\n".join((ROOT / "README.md").read_text().splitlines()[:25])
    assert "make demo" in first_screen and "make test" in first_screen


def test_ci_runs_the_readme_test_command() -> None:
    assert "make test" in (ROOT / ".ci" / "run").read_text()


def test_the_demo_recipe_runs(capsys: pytest.CaptureFixture[str]) -> None:
    """`make demo` runs `apg ...`; run the same arguments in-process."""
    makefile = (ROOT / "Makefile").read_text()
    recipe = re.search(r"^demo:.*\n\t(.+)$", makefile, re.MULTILINE)
    assert recipe is not None
    words = shlex.split(recipe.group(1))
    assert words[0].endswith("/apg")
    assert main(words[1:]) == 0
    assert "closed loop:" in capsys.readouterr().out
