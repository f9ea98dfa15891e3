"""Human populations: lawful is exactly the old drivers, each population changes what
it says it changes and nothing else, and every draw replays from the case seed."""

from __future__ import annotations

import json
import math
import os
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from clients.drivers import HDV_TYPES, DriverParams, HdvDriver
from clients.humans import POPULATIONS, Population, Spread, Switch, load_population, population
from clients.scenario import Scenario, ScenarioVehicle, sample_scenario
from clients.world import drivers_for, run_closed_loop
from solver.geometry import default_map

MAP = default_map()


def _run(sc: Scenario, seed: int, humans: Population | None) -> np.ndarray:
    res = run_closed_loop(MAP, sc, None, drivers_for(sc, seed, humans=humans), time_limit_s=12.0)
    return res.s_m


def test_lawful_is_exactly_the_drivers_every_table_ran() -> None:
    sc = sample_scenario(MAP, 11, penetration=0.0)
    assert POPULATIONS["lawful"].retype(sc) is sc
    assert np.array_equal(_run(sc, 11, None), _run(sc, 11, POPULATIONS["lawful"]))
    for d in drivers_for(sc, 11, humans=POPULATIONS["lawful"]):
        assert isinstance(d, HdvDriver) and d.rule == "lawful" and d.switch_to is None
        assert d.params == DriverParams()


def test_a_type_mix_redraws_types_and_nothing_else() -> None:
    sc = sample_scenario(MAP, 4, penetration=0.5)
    all_aggressive = POPULATIONS["aggressive-100"].retype(sc)
    for old, new in zip(sc.vehicles, all_aggressive.vehicles, strict=True):
        assert (old.kind, old.path_index, old.s_m, old.v_mps) == (new.kind, new.path_index,
                                                                   new.s_m, new.v_mps)  # fmt: skip
        assert new.driver_type == ("" if old.kind == "cav" else "aggressive")
    half = [POPULATIONS["aggressive-50"].retype(sample_scenario(MAP, s, penetration=0.0))
            for s in range(60)]  # fmt: skip
    share = np.mean([v.driver_type == "aggressive" for sc in half for v in sc.vehicles])
    assert 0.4 < share < 0.6  # 480 drivers at 0.5: 3.9 sd either side


def test_the_paper_population_plays_the_game_alone() -> None:
    """Two drivers arriving together on crossing paths: lawful ones sort out who goes;
    the game alone lets them meet (the failure the paper's method exists to handle)."""
    seeds = range(4)
    met = 0
    for s in seeds:
        sc = sample_scenario(MAP, s, penetration=0.0)
        lawful = run_closed_loop(MAP, sc, None, drivers_for(sc, s))
        paper = run_closed_loop(MAP, sc, None, drivers_for(sc, s, humans=POPULATIONS["paper"]))
        assert not lawful.collided
        met += paper.collided or min((e.pet_s for e in paper.pet), default=9.0) < 1.0
        for d in drivers_for(sc, s, humans=POPULATIONS["paper"]):
            assert isinstance(d, HdvDriver) and d.rule == "game"
    assert met >= 2


def _crossing(s_k: float, v_k: float, s_o: float, v_o: float) -> SimpleNamespace:
    paths = np.array([MAP.route_index("S", "N"), MAP.route_index("W", "E")])
    return SimpleNamespace(imap=MAP, s=np.array([s_k, s_o]), v=np.array([v_k, v_o]),
                           path_index=paths, kinds=("hdv", "hdv"))  # fmt: skip


def test_a_violator_moves_off_where_a_lawful_driver_yields() -> None:
    """Standing at its stop line while one comes at 10 m/s, 4 m before its own line
    (it would reach their zone 1.8 s sooner, more than a normal driver's lag), a lawful
    driver waits; a violator's own gap test reads a standing car's arrival as far off
    and it moves off."""
    line = MAP.paths[MAP.route_index("S", "N")].stop_line_s
    o_line = MAP.paths[MAP.route_index("W", "E")].stop_line_s
    traffic = _crossing(line - 0.3, 0.0, o_line - 4.0, 10.0)
    kind = HDV_TYPES["normal"]
    lawful = HdvDriver(kind, np.random.default_rng(0))
    violator = HdvDriver(kind, np.random.default_rng(0), rule="violator")
    a_lawful, a_violator = lawful.decide(0, traffic), violator.decide(0, traffic)
    assert lawful.holding and not violator.holding  # lawful creeps up to its line, no more
    assert a_violator == DriverParams().a_max_mps2 > a_lawful


def test_a_violator_past_its_line_brakes_only_when_the_gap_is_below_a_second() -> None:
    """Past its stop line, over a grid of where the other is: wherever its own game
    says the way is not clear, a violator brakes hard if the arrival gap is below 1 s
    and otherwise drives on; both happen on the grid."""
    from clients.drivers import _most_relevant_conflict, bayesian_action

    line = MAP.paths[MAP.route_index("S", "N")].stop_line_s
    o_line = MAP.paths[MAP.route_index("W", "E")].stop_line_s
    prm = DriverParams()
    seen = {True: 0, False: 0}
    for d_o in np.linspace(-8.0, 20.0, 29):
        for v_o in (3.0, 6.0, 9.0):
            traffic = _crossing(line + 1.0, 6.0, o_line - d_o, v_o)
            conflict = _most_relevant_conflict(0, traffic, prm)
            if conflict is None:
                continue
            o, cp_me, cp_o = conflict
            kind = HDV_TYPES["normal"]
            _, clear = bayesian_action(kind, float(traffic.s[0]), 6.0, cp_me,
                                       float(traffic.s[o]), v_o, cp_o, prm)  # fmt: skip
            if clear:
                continue
            violator = HdvDriver(kind, np.random.default_rng(0), rule="violator")
            gap = violator._arrival_gap_s(0, traffic, o, cp_me, cp_o)
            a = violator.decide(0, traffic)
            assert (a == prm.a_min_mps2) == (gap < 1.0)
            seen[gap < 1.0] += 1
    assert seen[True] and seen[False]


@given(st.integers(0, 10_000), st.sampled_from(sorted(HDV_TYPES)))
def test_a_spread_draws_each_drivers_numbers_within_their_ranges(seed: int, name: str) -> None:
    spread = Spread()
    kind = HDV_TYPES[name]
    own, prm = spread.draw(kind, DriverParams(), np.random.default_rng(seed))
    again, prm2 = spread.draw(kind, DriverParams(), np.random.default_rng(seed))
    assert (own, prm) == (again, prm2)  # replays from its stream
    lo, hi = spread.reaction_range_s
    assert round(lo / 0.1) <= prm.reaction_ticks <= round(hi / 0.1)
    assert spread.speed_range_mps[0] <= own.v_max_mps <= spread.speed_range_mps[1]
    # one factor scales the critical gap and the lag together
    assert math.isclose(own.ttc_s / kind.ttc_s, own.lag_s / kind.lag_s, rel_tol=1e-12)
    assert (own.efficiency, own.comfort, own.safety) == (kind.efficiency, kind.comfort,
                                                         kind.safety)  # fmt: skip


def test_a_spread_population_spreads_reaction_times_around_the_published_median() -> None:
    pop = POPULATIONS["heterogeneous"]
    rng = np.random.default_rng(0)
    drivers = [pop.driver("normal", k, s, rng, DriverParams()) for s in range(40) for k in range(8)]
    ticks = [d.params.reaction_ticks for d in drivers]
    assert 6 <= np.median(ticks) <= 9  # median 0.75 s
    assert len(set(ticks)) >= 5


def test_a_switching_driver_changes_type_once_at_its_time() -> None:
    pop = Population("all-switch", "", switch=Switch(share=1.0, window_s=(0.5, 0.5)))
    drv = pop.driver("conservative", 0, 3, np.random.default_rng(0), DriverParams())
    assert drv.switch_at_s == 0.5 and drv.switch_to is not None
    assert drv.switch_to.name != "conservative"
    traffic = _crossing(10.0, 8.0, 10.0, 8.0)
    for _ in range(4):
        drv.decide(0, traffic)
    assert drv.kind.name == "conservative"
    drv.decide(0, traffic)  # the fifth tick: 0.5 s
    assert drv.kind.name != "conservative" and drv.switch_to is None


def test_every_population_leaves_positions_speeds_and_noise_alone() -> None:
    """The same case under every population: the same vehicles, and every human's noise
    from the stream it always had (the first draw of each is the same)."""
    sc = sample_scenario(MAP, 5, penetration=0.25)
    base = [d for d in drivers_for(sc, 5) if isinstance(d, HdvDriver)]
    first = [d.rng.normal() for d in base]
    for pop in POPULATIONS.values():
        other = pop.retype(sc)
        assert [(v.path_index, v.s_m, v.v_mps, v.kind) for v in other.vehicles] == [
            (v.path_index, v.s_m, v.v_mps, v.kind) for v in sc.vehicles
        ]
        mine = [d for d in drivers_for(other, 5, humans=pop) if isinstance(d, HdvDriver)]
        assert [d.rng.normal() for d in mine] == first


def test_a_population_file_reads_and_a_bad_one_says_why(tmp_path) -> None:  # type: ignore[no-untyped-def]
    good = tmp_path / "mine.json"
    good.write_text(json.dumps({"name": "mine", "rule": "game", "violators": 0.1,
                                "mix": {"aggressive": 1}, "spread": True,
                                "switch": {"share": 0.2, "window_s": [1, 2]}}))  # fmt: skip
    pop = population(str(good))
    assert pop == load_population(good)
    assert pop.rule == "game" and pop.mix == (("aggressive", 1.0),) and pop.spread == Spread()
    assert pop.switch == Switch(0.2, (1.0, 2.0))
    assert population(str(good)) is pop  # read once however many trials name it
    good.write_text(json.dumps({"name": "mine2"}))
    os.utime(good, ns=(1, 2_000_000_000))  # a mtime of its own, whatever the clock's grain
    assert population(str(good)).name == "mine2"  # and again once it changed
    with pytest.raises(ValueError, match="population file"):
        population(str(tmp_path / "missing.json"))
    for bad, why in (({"name": "x", "rule": "anarchy"}, "rule"),
                     ({"name": "x", "violators": 2}, "violators"),
                     ({"name": "x", "mix": {"reckless": 1}}, "mix"),
                     ({"name": "x", "colour": "red"}, "keys"),
                     ({"rule": "game"}, "name")):  # fmt: skip
        path = tmp_path / "bad.json"
        path.write_text(json.dumps(bad))
        with pytest.raises(ValueError, match=why):
            load_population(path)
    with pytest.raises(ValueError, match="unknown human population"):
        population("reckless")


def test_a_hand_made_scenario_keeps_its_types_under_lawful() -> None:
    sc = Scenario(0, (ScenarioVehicle("a", "hdv", 0, 10.0, 5.0, "conservative"),))
    assert POPULATIONS["lawful"].retype(sc).vehicles[0].driver_type == "conservative"
    assert POPULATIONS["aggressive-100"].retype(sc).vehicles[0].driver_type == "aggressive"
