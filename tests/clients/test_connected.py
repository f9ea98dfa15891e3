"""The connected human (``ConnectedHdvDriver``): per-tick compliance, the default, and a
compliance decided once per run (``per_run``), as ``apg field`` sweeps it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from clients.drivers import HDV_TYPES, ConnectedHdvDriver, HdvDriver
from clients.scenario import Scenario, ScenarioVehicle, load_scenario
from clients.world import World, drivers_for
from solver.geometry import default_map

MAP = default_map()
ADVICE = -1.25  # [m/s^2] an advisory no human of the model drives by itself


def _world() -> World:
    """One connected human alone on its road, 40 m before its stop line at 8 m/s."""
    route = MAP.route_index("S", "N")
    veh = ScenarioVehicle("c", "chdv", route, MAP.paths[route].stop_line_s - 40, 8.0, "normal")
    return World(MAP, Scenario(0, (veh,)))


def _human(seed: int) -> HdvDriver:
    return HdvDriver(HDV_TYPES["normal"], np.random.default_rng(seed))


def _drive(driver: ConnectedHdvDriver | HdvDriver, ticks: int = 40) -> list[float]:
    """The driver's accelerations over ``ticks`` steps with the advice every second tick."""
    world, out = _world(), []
    for tick in range(ticks):
        advisory = ADVICE if tick % 2 == 0 else None
        out.append(driver.act(0, world, advisory, tick))
        world.step(np.array([out[-1]]))
    return out


def test_a_driver_with_compliance_one_follows_every_advisory() -> None:
    driver = ConnectedHdvDriver(_human(3), 1.0, per_run=True, rng=np.random.default_rng(0))
    got = _drive(driver)
    assert driver.follows is True
    assert got[0::2] == [ADVICE] * 20  # every advised tick: the advice
    assert all(a != ADVICE for a in got[1::2])  # between advisories: its type's


def test_a_driver_with_compliance_zero_follows_none() -> None:
    """It drives exactly as the same human without an on-board unit: the per-run
    decision leaves the human's noise stream alone."""
    driver = ConnectedHdvDriver(_human(3), 0.0, per_run=True, rng=np.random.default_rng(0))
    assert driver.follows is False
    assert _drive(driver) == _drive(_human(3))


def test_the_per_run_decision_is_drawn_once_and_replays_from_its_seed() -> None:
    def follows(p: float, seed: int) -> bool:
        d = ConnectedHdvDriver(_human(1), p, per_run=True, rng=np.random.default_rng(seed))
        return bool(d.follows)

    seeds = range(400)
    for p in (0.25, 0.5, 0.75):
        drawn = [follows(p, s) for s in seeds]
        assert drawn == [follows(p, s) for s in seeds]  # the same seed, the same decision
        assert abs(np.mean(drawn) - p) < 0.08  # a Bernoulli(p) decision (4.5 sd at 400)
    # one uniform draw per seed: who follows at 0.25 follows at 0.5 and 0.75
    for s in seeds:
        assert follows(0.25, s) <= follows(0.5, s) <= follows(0.75, s)
    # and it holds for the whole run: at 0.5 a driver follows all advised ticks or none
    for s in range(6):
        d = ConnectedHdvDriver(_human(2), 0.5, per_run=True, rng=np.random.default_rng(s))
        advised = _drive(d)[0::2]
        assert advised == [ADVICE] * 20 if d.follows else ADVICE not in advised


def test_the_default_still_draws_every_tick() -> None:
    driver = ConnectedHdvDriver(_human(5), 0.5)
    advised = _drive(driver)[0::2]
    assert driver.follows is None
    assert 0 < advised.count(ADVICE) < len(advised)  # some ticks it follows, some not


def test_a_following_driver_still_brakes_for_the_car_ahead() -> None:
    """Advice to press on behind a car standing 10 m ahead: it brakes instead."""
    route = MAP.route_index("S", "N")
    line = MAP.paths[route].stop_line_s
    vehicles = (ScenarioVehicle("h", "hdv", route, line - 2, 0.0, "normal"),
                ScenarioVehicle("c", "chdv", route, line - 16, 8.0, "normal"))  # fmt: skip
    world = World(MAP, Scenario(0, vehicles))
    driver = ConnectedHdvDriver(_human(0), 1.0, per_run=True, rng=np.random.default_rng(0))
    assert driver.act(1, world, 2.0, 0) < -1.0


def test_bad_compliance_and_a_per_run_decision_without_its_stream_are_refused() -> None:
    with pytest.raises(ValueError, match="compliance"):
        ConnectedHdvDriver(_human(0), 1.5)
    with pytest.raises(ValueError, match="rng"):
        ConnectedHdvDriver(_human(0), 0.5, per_run=True)


def test_drivers_for_decides_per_run_and_leaves_every_other_stream_alone(tmp_path: Path) -> None:
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"vehicles": [
        {"vehicle_id": "a", "kind": "cav", "entry": "S", "exit": "N", "distance_m": 40,
         "v_mps": 8},
        {"vehicle_id": "h", "kind": "hdv", "entry": "E", "exit": "W", "distance_m": 35,
         "v_mps": 7},
        {"vehicle_id": "c", "kind": "chdv", "entry": "W", "exit": "E", "distance_m": 30,
         "v_mps": 7, "compliance": 1.0},
        {"vehicle_id": "d", "kind": "chdv", "entry": "N", "exit": "S", "distance_m": 30,
         "v_mps": 7},
    ]}))  # fmt: skip
    sc = load_scenario(MAP, path)
    assert [v.compliance for v in sc.vehicles] == [None, None, 1.0, None]
    tick = drivers_for(sc, 7, compliance=0.0)
    once = drivers_for(sc, 7, compliance=0.0, compliance_per_run=True)
    c_tick, d_tick, c_once, d_once = tick[2], tick[3], once[2], once[3]
    assert isinstance(c_once, ConnectedHdvDriver) and isinstance(d_once, ConnectedHdvDriver)
    assert isinstance(c_tick, ConnectedHdvDriver) and isinstance(d_tick, ConnectedHdvDriver)
    assert (c_once.compliance, d_once.compliance) == (1.0, 0.0)  # the file's, else the call's
    assert (c_once.follows, d_once.follows) == (True, False)
    assert not c_tick.per_run and c_tick.follows is None and c_tick.compliance == 1.0

    # every vehicle's own stream is the one it had without the per-run decision
    def stream(driver: object) -> dict:
        own = driver.human if isinstance(driver, ConnectedHdvDriver) else driver
        return own.rng.bit_generator.state  # type: ignore[attr-defined]

    assert [stream(a) for a in tick] == [stream(b) for b in once]


def test_a_compliance_is_a_connected_humans_only(tmp_path: Path) -> None:
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"vehicles": [
        {"vehicle_id": "h", "kind": "hdv", "entry": "E", "exit": "W", "distance_m": 35,
         "v_mps": 7, "compliance": 0.5}]}))  # fmt: skip
    with pytest.raises(ValueError, match="compliance"):
        load_scenario(MAP, path)
