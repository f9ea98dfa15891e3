"""The one IDM: the law's fixed points, and the baselines' old car-following laws
reproduced float for float (the drivers' old law: tests/clients/test_drivers.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from solver.baselines.idfst import IDFST_IDM
from solver.baselines.pidm import PIDM_IDM
from solver.idm import IdmParams


def _old_pidm_free(v: np.ndarray) -> np.ndarray:
    """``solver.baselines.pidm.IdmParams.free`` before the one IDM (defaults inlined)."""
    return np.asarray(2.0 * (1.0 - (np.maximum(v, 0.0) / 10.0) ** 5.0))


def _old_pidm_follow(v: np.ndarray, v_lead: np.ndarray, gap_m: np.ndarray) -> np.ndarray:
    """``solver.baselines.pidm.IdmParams.follow`` before the one IDM."""
    v = np.maximum(v, 0.0)
    dyn = v * 2.0 + v * (v - v_lead) / (2.0 * math.sqrt(2.0 * 2.0))
    want = 2.0 + np.maximum(dyn, 0.0)
    return np.asarray(_old_pidm_free(v) - 2.0 * (want / np.maximum(gap_m, 0.01)) ** 2)


def _old_idfst_law(v: np.ndarray, gap: np.ndarray, on: np.ndarray) -> np.ndarray:
    """The IDM of ``IdfstPlanner._follow`` before the one IDM, over a leader matrix."""
    sqrt_ab = 2.0 * math.sqrt(2.0 * 2.0)
    dv = v[:, None] - v[None, :]
    s_star = 2.0 + np.maximum(0.0, v[:, None] * 1.0 + v[:, None] * dv / sqrt_ab)
    ratio = np.where(on, s_star / np.maximum(gap, 0.1), 0.0)
    interact = np.max(ratio, axis=1) ** 2
    return np.asarray(2.0 * (1.0 - (v / 10.0) ** 4.0 - interact))


def _idfst_law(idm: IdmParams, v: np.ndarray, gap: np.ndarray, on: np.ndarray) -> np.ndarray:
    """What ``IdfstPlanner._follow`` computes now."""
    s_star = idm.desired_gap_m(v[:, None], v[None, :])
    ratio = np.where(on, s_star / np.maximum(gap, idm.min_gap_m), 0.0)
    return idm.accel(v, np.max(ratio, axis=1) ** 2)


def _speeds(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.uniform(0.0, 12.0, n)
    v[rng.random(n) < 0.1] = 0.0
    return v


def test_pidm_computes_the_floats_it_computed_before() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        n = 5000
        v, v_lead = _speeds(rng, n), _speeds(rng, n)
        gap = rng.uniform(-5.0, 60.0, n)
        gap[rng.random(n) < 0.05] = 0.0
        assert np.array_equal(PIDM_IDM.free_accel(v), _old_pidm_free(v))
        assert np.array_equal(PIDM_IDM.follow(v, v_lead, gap), _old_pidm_follow(v, v_lead, gap))


def test_idfst_computes_the_floats_it_computed_before() -> None:
    rng = np.random.default_rng(1)
    for _ in range(200):
        n = int(rng.integers(1, 12))
        v = _speeds(rng, n)
        v[rng.random(n) < 0.1] = -1e-15  # a rounding error below zero in the rollout
        gap = rng.uniform(-3.0, 80.0, (n, n))
        on = rng.random((n, n)) < 0.4
        gap = np.where(on, gap, np.inf)
        assert np.array_equal(_idfst_law(IDFST_IDM, v, gap, on), _old_idfst_law(v, gap, on))


def test_the_bracket_form_differs_only_in_the_last_bit_and_not_for_a_power_of_two() -> None:
    """Why ``bracket`` is a parameter: a(1 - p - i) and a(1 - p) - a i agree exactly for
    a = 2 (iDFST's), not for every a."""
    rng = np.random.default_rng(2)
    v, inter = _speeds(rng, 20000), rng.uniform(0.0, 3.0, 20000)
    for a, same in ((2.0, True), (1.5, False)):
        sub, br = IdmParams(a_max_mps2=a), IdmParams(a_max_mps2=a, bracket=True)
        x, y = sub.accel(v, inter), br.accel(v, inter)
        assert np.array_equal(x, y) == same
        assert np.allclose(x, y, rtol=0.0, atol=1e-14)


def test_the_law_at_its_fixed_points() -> None:
    idm = IdmParams(a_max_mps2=1.5, b_mps2=2.5, v0_mps=12.0, s0_m=2.0, headway_s=1.5)
    assert idm.free_accel(0.0) == pytest.approx(1.5)
    assert idm.free_accel(12.0) == pytest.approx(0.0)
    assert idm.free_accel(np.array([-1.0]))[0] == pytest.approx(1.5)  # max(v, 0)
    # standing behind a standing leader at the standstill gap: the free term cancels
    assert idm.follow(0.0, 0.0, 2.0) == pytest.approx(0.0)
    # equal speeds: s* = s0 + v T; closing in raises it, a receding leader lowers it
    assert idm.desired_gap_m(10.0, 10.0) == pytest.approx(17.0)
    assert idm.desired_gap_m(10.0, 8.0) > 17.0 > idm.desired_gap_m(10.0, 12.0)
    floored = IdmParams(gap_floor="desired")
    assert floored.desired_gap_m(10.0, 40.0) == 0.0  # the whole s* at zero
    assert IdmParams().desired_gap_m(10.0, 40.0) == 2.0  # only its dynamic part
    assert IdmParams(min_gap_m=0.5).interaction(0.0, 0.0, 0.0) == pytest.approx(16.0)
    # scalars stay scalars (libm's pow), arrays stay arrays (numpy's)
    assert isinstance(idm.follow(5.0, 4.0, 20.0), float)
    assert idm.follow(np.full(3, 5.0), 4.0, 20.0).shape == (3,)


@pytest.mark.parametrize(
    "kwargs",
    [{"a_max_mps2": 0.0}, {"b_mps2": -1.0}, {"v0_mps": 0.0}, {"delta": 0.0}, {"s0_m": -1.0},
     {"min_gap_m": -0.1}, {"gap_floor": "none"}],
)  # fmt: skip
def test_bad_constants_are_refused(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        IdmParams(**kwargs)  # type: ignore[arg-type]
