"""The reference numerics: ``apg experiment`` re-runs itself in them."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import pytest

from lab.numerics import REFERENCE, in_effect, is_reference, reference_env

APPLIES = not is_reference({})  # an empty environment lacks it only where it applies


def test_the_reference_goes_on_top_of_the_environment() -> None:
    env = reference_env({"PATH": "/bin", "OPENBLAS_CORETYPE": "SkylakeX"})
    assert env["PATH"] == "/bin"
    assert is_reference(env)
    if APPLIES:
        assert env["OPENBLAS_CORETYPE"] == "Haswell"
        assert not is_reference({"PATH": "/bin"})
    assert set(in_effect()) == set(REFERENCE)


@pytest.mark.skipif(not APPLIES, reason="the reference is for x86-64 with AVX2 and FMA")
def test_apg_experiment_runs_in_the_reference_whatever_it_was_started_with(
    tmp_path: pathlib.Path,
) -> None:
    env = {k: v for k, v in os.environ.items() if k not in REFERENCE}
    env["OPENBLAS_CORETYPE"] = "Prescott"  # what a caller might have set
    out = subprocess.run(
        [sys.executable, "-m", "apg", "experiment", "compare", "--trials", "1", "--rates", "1",
         "--methods", "fcfs", "--workers", "1", "--out", str(tmp_path), "--json"],
        env=env, capture_output=True, text=True, timeout=300, check=True,
    )  # fmt: skip
    assert json.loads(out.stdout)["numerics"] == dict(REFERENCE)
    assert json.loads((tmp_path / "results.json").read_text())["numerics"] == dict(REFERENCE)
