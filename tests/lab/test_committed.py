"""The committed results' named cases, as docs/results.md tells them, still happen:
run in the reference numerics the committed tables were run in (:mod:`lab.numerics`),
in a process of their own, so that they hold on any machine and not only this one."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

import pytest

from lab.numerics import is_reference, reference_env

pytestmark = pytest.mark.slow

RUN = """
import json, sys
from lab.trial import Trial, run_trial
out = []
for method, rate, seed, options, humans, guard in json.loads(sys.argv[1]):
    r = run_trial(Trial(method, rate, seed, tuple(map(tuple, options)), humans=humans,
                        human_guard=guard))
    out.append({"success": r.success, "collided": r.collided, "cleared": r.cleared})
print(json.dumps(out))
"""


def _outcomes(
    *trials: tuple[str, float, int, dict[str, bool]],
    humans: str = "lawful",
    env: dict[str, str] | None = None,
    guard: bool = False,
) -> list[dict[str, Any]]:
    """The trials' outcomes; by default without the human guard, as the committed tables
    were run (they predate it)."""
    args = json.dumps([[m, p, s, sorted(o.items()), humans, guard] for m, p, s, o in trials])
    done = subprocess.run([sys.executable, "-c", RUN, args], env=env or reference_env(),
                          capture_output=True, text=True, timeout=600, check=True)  # fmt: skip
    out: list[dict[str, Any]] = json.loads(done.stdout)
    return out


def test_case_71_collides_without_the_preference_update_and_clears_with_it() -> None:
    without, full = _outcomes(("apg", 0.75, 71, {"use_bp": False, "use_shapley": True}),
                              ("apg", 0.75, 71, {}))  # fmt: skip
    assert without["collided"] and not without["success"]
    assert full["success"] and not full["collided"]
    # with the human guard (7e3b165) the CAV that BP kept back is held anyway: both clear
    without, full = _outcomes(("apg", 0.75, 71, {"use_bp": False, "use_shapley": True}),
                              ("apg", 0.75, 71, {}), guard=True)  # fmt: skip
    assert without["success"] and full["success"]


@pytest.mark.skipif(is_reference({}), reason="no reference numerics on this CPU")
def test_case_97_clears_in_the_reference_and_with_generic_blas_kernels() -> None:
    """The case docs/results.md names for why the numerics are pinned: the full APG's
    case 97 at 87.5 % clears in the reference (the comparison's 600 of 600); when
    OpenBLAS's generic kernels do the same arithmetic in another order it stalled (a
    CAV crawling from its stop line towards a human who stood waiting for it) until
    the decision step learnt to break a mutual wait (solver.advice)."""
    (ref,) = _outcomes(("apg", 0.875, 97, {}))
    (generic,) = _outcomes(("apg", 0.875, 97, {}),
                           env={**reference_env(), "OPENBLAS_CORETYPE": "Prescott"})  # fmt: skip
    assert ref["success"] and generic["success"]


def test_four_cavs_crawling_in_the_box_are_let_go() -> None:
    """Case 18 of the stress cell ``paper`` at 87.5 %: four CAVs crawled in the box
    from 10 s to the end under feasible plans (results/stress at 617e28d); the
    mutual-wait break lets them out one crossing-free set at a time.  (With the human
    guard it collides at 7.8 s instead: docs/results.md, "The human guard".)"""
    (case,) = _outcomes(("apg", 0.875, 18, {}), humans="paper")
    assert case["success"] and not case["collided"]
