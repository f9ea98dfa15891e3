"""The README's two commands exist and the demo's command runs."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_readme_first_screen_names_the_two_commands() -> None:
    first_screen = "\n".join((ROOT / "README.md").read_text().splitlines()[:25])
    assert "make demo" in first_screen and "make test" in first_screen


def test_ci_runs_the_readme_test_command() -> None:
    assert "make test" in (ROOT / ".ci" / "run").read_text()


def test_the_demo_recipe_is_apg_demo() -> None:
    """`make demo` runs `apg demo` with arguments the command takes (the demo itself runs
    end to end in tests/apg/test_vehicles.py)."""
    from apg.cli import parser

    makefile = (ROOT / "Makefile").read_text()
    recipe = re.search(r"^demo:.*\n\t(.+)$", makefile, re.MULTILINE)
    assert recipe is not None
    words = shlex.split(recipe.group(1))
    assert words[0].endswith("/apg")
    args = parser().parse_args(words[1:])
    assert args.command == "demo" and args.http_port == 8000


def test_the_readme_shows_the_demo_output_and_its_plot() -> None:
    text = (ROOT / "README.md").read_text()
    assert "vehicles cleared, 0 collisions" in text
    plot = re.search(r"!\[[^\]]*\]\(([^)]+\.png)\)", text)
    assert plot is not None and (ROOT / plot.group(1)).is_file()
    assert "curl -s http://127.0.0.1:8000/v1/health" in text and "apg obu" in text


def test_every_test_the_probe_table_names_exists() -> None:
    """docs/service.md's table of the probe's findings names the test that re-runs each:
    every one of them is a test function of that file (so the table cannot go stale)."""
    doc = (ROOT / "docs" / "service.md").read_text()
    table = doc.split("## The probe of issue 15", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in table.splitlines() if line.startswith("| ") and "---" not in line]
    named = re.findall(r"`([a-z_/]+\.py)::(test_\w+)`", table)
    assert len(rows) >= 20 and len(named) >= 25
    for path, name in named:
        source = (ROOT / "tests" / path).read_text()
        assert re.search(rf"^def {name}\(", source, re.MULTILINE), f"tests/{path}::{name}"
    for path in set(re.findall(r"`([a-z_]+/test_[a-z_]+\.py)`", table)):
        assert (ROOT / "tests" / path).is_file(), path
