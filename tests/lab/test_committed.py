"""The committed results' named cases, as docs/results.md tells them, still happen.

Case 71 at 75 % collides without the preference update and clears with the full APG;
case 97 at 87.5 % is the full APG's one stall (docs/results.md, "The updates show where
the failures are" and "The remaining failures are stalls")."""

from __future__ import annotations

import pytest

from lab.trial import Trial, run_trial

pytestmark = pytest.mark.slow


def test_case_71_collides_without_the_preference_update_and_clears_with_it() -> None:
    without = run_trial(Trial("apg", 0.75, 71, (("use_bp", False), ("use_shapley", True))))
    full = run_trial(Trial("apg", 0.75, 71))
    assert without.collided and not without.success
    assert full.success and not full.collided


def test_case_97_is_the_full_apgs_stall() -> None:
    res = run_trial(Trial("apg", 0.875, 97))
    assert not res.collided and not res.cleared
