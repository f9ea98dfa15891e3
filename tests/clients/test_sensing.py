"""Sensing and communication in the closed loop: the RSU's view under a profile is the
registry's (latest state, extrapolated), noise and loss are what the profile says, a
human's acceleration is estimated from its states, and the deadline drops a late plan
for the fallback."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from clients.scenario import sample_scenario
from clients.sensing import SENSING, Channel, Observer, Sensing, sensing
from clients.world import drivers_for, run_closed_loop
from solver.apg import APGPlanner
from solver.geometry import default_map

MAP = default_map()
KINDS = ("cav", "hdv", "chdv")


def _constant_accel(tick: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Three vehicles at constant accelerations 1, -0.5 and 0 m/s^2 from 8 m/s."""
    a = np.array([1.0, -0.5, 0.0])
    t = 0.1 * tick
    return 10.0 + 8.0 * t + 0.5 * a * t * t, 8.0 + a * t, a


def test_a_late_state_is_extrapolated_to_the_tick_as_the_registry_does() -> None:
    late = Sensing("late", state_latency_ticks=3)
    obs = Observer(late, np.random.default_rng(0))
    for tick in range(10):
        s, v, a = _constant_accel(tick)
        obs.measure(tick, s, v, a, KINDS)
        rows, snap = obs.snapshot(tick, np.arange(3), ("a", "b", "c"), KINDS, np.zeros(3, int))
        if tick < 3:
            assert snap == []  # nothing has arrived yet
            continue
        assert list(rows) == [0, 1, 2]
        # measured 0.3 s ago, extrapolated with its (reported) acceleration: exact
        assert np.allclose([x.s_m for x in snap], s) and np.allclose([x.v_mps for x in snap], v)


def test_noise_and_loss_are_what_the_profile_says() -> None:
    noisy = Sensing("noisy", position_sd_m=0.3, speed_sd_mps=0.2, state_loss=0.2)
    obs = Observer(noisy, np.random.default_rng(1))
    errors_s, errors_v, heard = [], [], 0
    s, v, a = np.full(50, 40.0), np.full(50, 6.0), np.zeros(50)
    kinds = ("cav",) * 50
    for tick in range(200):
        obs.measure(tick, s, v, a, kinds)
        fresh = [k for k, h in obs._latest.items() if h.tick == tick]
        heard += len(fresh)
        errors_s += [obs._latest[k].s_m - 40.0 for k in fresh]
        errors_v += [obs._latest[k].v_mps - 6.0 for k in fresh]
    assert abs(heard / (200 * 50) - 0.8) < 0.02  # 10,000 states, 20 % lost
    assert abs(np.std(errors_s) - 0.3) < 0.01 and abs(np.mean(errors_s)) < 0.01
    assert abs(np.std(errors_v) - 0.2) < 0.01


def test_a_humans_acceleration_is_estimated_from_its_states() -> None:
    """The human's executed acceleration is never read; from exact states the smoothed
    finite difference converges to it, from noisy ones it stays near it on average."""
    exact = Observer(Sensing("est", estimate_human_accel=True), np.random.default_rng(0))
    noisy = Observer(SENSING["field"], np.random.default_rng(0))
    estimates = []
    for tick in range(40):
        s, v, _ = _constant_accel(tick)
        for obs in (exact, noisy):
            obs.measure(tick, s, v, np.array([9.0, 9.0, 9.0]), KINDS)  # reported: nonsense
        if tick >= 20 and 1 in noisy._latest:
            estimates.append(noisy._latest[1].a_mps2)
    assert exact._latest[1].a_mps2 == pytest.approx(-0.5, abs=1e-9)  # the HDV: estimated
    assert exact._latest[0].a_mps2 == 9.0  # a CAV reports its own
    assert abs(np.mean(estimates) + 0.5) < 1.0  # 0.2 m/s noise over 0.1 s: noisy, unbiased


def test_the_channel_delays_and_loses_advisories() -> None:
    ch = Channel(2, 0.0, np.random.default_rng(0))
    ch.send(0, {3: 1.5})
    assert ch.receive(0) == {} and ch.receive(1) == {} and ch.receive(2) == {3: 1.5}
    lossy = Channel(0, 0.3, np.random.default_rng(0))
    got = 0
    for tick in range(2000):
        lossy.send(tick, {0: 1.0})
        got += len(lossy.receive(tick))
    assert abs(got / 2000 - 0.7) < 0.03


def test_the_perfect_profile_is_the_ground_truth_every_table_ran() -> None:
    sc = sample_scenario(MAP, 2, penetration=0.5)
    plain = run_closed_loop(MAP, sc, APGPlanner(MAP), drivers_for(sc, 2), time_limit_s=8.0)
    same = run_closed_loop(MAP, sc, APGPlanner(MAP), drivers_for(sc, 2), time_limit_s=8.0,
                           sensing=SENSING["perfect"])  # fmt: skip
    assert np.array_equal(plain.s_m, same.s_m)
    with pytest.raises(ValueError, match="unknown sensing profile"):
        sensing("telepathy")


def test_a_sensed_run_replays_without_a_deadline_and_falls_back_past_one() -> None:
    sc = sample_scenario(MAP, 2, penetration=0.5)
    no_deadline = replace(SENSING["field"], name="field-untimed", deadline_s=None)
    runs = [run_closed_loop(MAP, sc, APGPlanner(MAP), drivers_for(sc, 2), time_limit_s=6.0,
                            sensing=no_deadline) for _ in range(2)]  # fmt: skip
    assert np.array_equal(runs[0].s_m, runs[1].s_m) and runs[0].overrun_ticks == 0
    perfect = run_closed_loop(MAP, sc, APGPlanner(MAP), drivers_for(sc, 2), time_limit_s=6.0)
    assert not np.array_equal(runs[0].s_m, perfect.s_m)  # the RSU saw something else
    hopeless = replace(no_deadline, name="hopeless", deadline_s=1e-7)
    late = run_closed_loop(MAP, sc, APGPlanner(MAP), drivers_for(sc, 2), time_limit_s=3.0,
                           sensing=hopeless)  # fmt: skip
    assert late.rsu_ticks > 0 and late.overrun_ticks == late.fallback_ticks == late.rsu_ticks
