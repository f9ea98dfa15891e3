"""Human populations: who the human drivers of an experiment are (docs/simulator.md,
"Human populations").

A :class:`Population` says how its drivers take their turn at the junction
(:attr:`Population.rule`), which share of them ignore the right of way, which types
they are (a mix that may differ from the planner's prior, ``TYPE_PRIOR``), whether
each driver's numbers are its own (:class:`Spread`) and whether drivers switch type
in the middle of a run.  :data:`POPULATIONS` holds the named ones, ``--humans NAME``
on the command line; :func:`load_population` reads one from a JSON file.

Every draw comes from streams of the case seed that no other part uses (the type mix
``[seed, 5, k]``, a driver's own numbers ``[seed, 6, k]``), so the positions, speeds
and noise of a case are the same under every population, and ``lawful`` (what every
table before the populations ran) builds exactly the drivers it always did.

Each population is calibrated on all-human traffic with no RSU before any planner
runs on it (``apg experiment calibrate``, results/calibration/); what each figure is
set against is its :attr:`Population.set_against`.
"""

from __future__ import annotations

import functools
import json
import math
import pathlib
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from clients.drivers import DT_S, HDV_TYPES, TYPE_PRIOR, DriverParams, HdvDriver, HdvType
from clients.scenario import Scenario

__all__ = [
    "POPULATIONS",
    "REAL_WORLD",
    "RULES",
    "Population",
    "Spread",
    "Switch",
    "load_population",
    "population",
]

RULES = ("lawful", "game")


@dataclass(frozen=True)
class Spread:
    """Per-driver heterogeneity: each driver's numbers drawn once per run.

    * the critical gap (the type's TTC threshold) and the lag, both multiplied by one
      log-normal factor of median 1 and log-sd ``gap_sigma``: gap-acceptance studies
      find critical gaps spread across drivers with a standard deviation of the order
      of 10-20 % of their mean (Brilon, Koenig and Troutbeck 1999, Transp. Res. B 33);
    * the perception-reaction time, log-normal with median ``reaction_median_s`` and
      log-sd ``reaction_sigma``, clipped to ``reaction_range_s``: about 0.7-0.75 s for
      an expected event, 1.25 s unexpected, 1.5 s a surprise (Green 2000, Transp. Hum.
      Factors 2(3)); the log-normal shape as Johansson and Rumar (1971, Hum. Factors 13);
    * the desired speed, normal around the type's with a coefficient of variation
      ``speed_cv`` (free-flow speeds of one road typically spread 10-15 %), clipped to
      ``speed_range_mps``.
    """

    gap_sigma: float = 0.15
    reaction_median_s: float = 0.75
    reaction_sigma: float = 0.3
    reaction_range_s: tuple[float, float] = (0.3, 1.5)
    speed_cv: float = 0.1
    speed_range_mps: tuple[float, float] = (6.0, 13.0)

    def __post_init__(self) -> None:
        lo, hi = self.reaction_range_s
        s_lo, s_hi = self.speed_range_mps
        if min(self.gap_sigma, self.reaction_sigma, self.speed_cv) < 0 or not (
            0 < lo <= self.reaction_median_s <= hi and 0 < s_lo <= s_hi
        ):
            raise ValueError(f"bad spread {self}")

    def draw(
        self, kind: HdvType, params: DriverParams, rng: np.random.Generator
    ) -> tuple[HdvType, DriverParams]:
        """One driver's type and numbers, its own."""
        gap = float(np.exp(rng.normal(0.0, self.gap_sigma)))
        reaction = float(np.exp(rng.normal(math.log(self.reaction_median_s), self.reaction_sigma)))
        reaction = float(np.clip(reaction, *self.reaction_range_s))
        speed = float(np.clip(rng.normal(kind.v_max_mps, self.speed_cv * kind.v_max_mps),
                              *self.speed_range_mps))  # fmt: skip
        own = replace(kind, ttc_s=kind.ttc_s * gap, lag_s=kind.lag_s * gap, v_max_mps=speed)
        return own, replace(params, reaction_ticks=max(1, round(reaction / DT_S)))


@dataclass(frozen=True)
class Switch:
    """A ``share`` of the drivers change type once, at a time drawn uniformly in
    ``window_s``, to another type drawn with the planner's prior over the rest."""

    share: float = 0.5
    window_s: tuple[float, float] = (3.0, 15.0)

    def __post_init__(self) -> None:
        if not 0.0 <= self.share <= 1.0 or not 0.0 <= self.window_s[0] <= self.window_s[1]:
            raise ValueError(f"bad switch {self}")


@dataclass(frozen=True)
class Population:
    """Who the human drivers are (see the module docstring).

    ``rule``: ``"lawful"``, the right-of-way layer over the game
    (:func:`clients.drivers.right_of_way`, every committed table before these), or
    ``"game"``, the paper's one-step Bayesian game alone, as in the authors' simulator:
    no stop-line holding, no right of way, only the game's action (and car following,
    which no driver gives up).  ``violators``: the share of drivers who take the way
    whenever their own TTC test says it is clear, ignoring who has the right of way,
    and brake (hard) for a conflict only when the arrival gap falls below 1 s.
    ``mix``: the type shares, or None for the scenario's own draw with ``TYPE_PRIOR``.
    """

    name: str
    summary: str
    rule: str = "lawful"
    violators: float = 0.0
    mix: tuple[tuple[str, float], ...] | None = None
    spread: Spread | None = None
    switch: Switch | None = None
    # what its all-human calibration figures are compared with, beyond REAL_WORLD
    set_against: str = ""

    def __post_init__(self) -> None:
        if self.rule not in RULES:
            raise ValueError(f"rule must be one of {', '.join(RULES)}, not {self.rule!r}")
        if not 0.0 <= self.violators <= 1.0:
            raise ValueError(f"violators is a share in [0, 1], not {self.violators}")
        if self.mix is not None:
            unknown = [t for t, _ in self.mix if t not in HDV_TYPES]
            weights = [w for _, w in self.mix]
            if unknown or min(weights) < 0 or sum(weights) <= 0:
                raise ValueError(f"mix names the types {', '.join(HDV_TYPES)} with weights >= 0")

    def retype(self, scenario: Scenario) -> Scenario:
        """``scenario`` with its humans' types redrawn from :attr:`mix` (unchanged
        without one); CAVs, positions and speeds stay as they are."""
        if self.mix is None:
            return scenario
        names = [t for t, _ in self.mix]
        weights = np.array([w for _, w in self.mix], dtype=float)
        vehicles = []
        for k, veh in enumerate(scenario.vehicles):
            if veh.kind != "cav":
                rng = np.random.default_rng([scenario.seed, 5, k])
                veh = replace(
                    veh, driver_type=names[int(rng.choice(len(names), p=weights / weights.sum()))]
                )
            vehicles.append(veh)
        return replace(scenario, vehicles=tuple(vehicles))

    def driver(
        self, type_name: str, k: int, seed: int, rng: np.random.Generator, params: DriverParams
    ) -> HdvDriver:
        """Vehicle ``k``'s human driver of case ``seed``: noise from ``rng`` (the
        stream it has always had), its own numbers from the stream ``[seed, 6, k]``."""
        kind = HDV_TYPES[type_name]
        if (
            self.rule == "lawful"
            and not self.violators
            and self.spread is None
            and self.switch is None
        ):
            return HdvDriver(kind, rng, params)  # exactly the drivers of every earlier table
        own = np.random.default_rng([seed, 6, k])
        violator = bool(own.random() < self.violators)
        if self.spread is not None:
            kind, params = self.spread.draw(kind, params, own)
        switch_at, switch_to = math.inf, None
        if self.switch is not None and own.random() < self.switch.share:
            switch_at = float(own.uniform(*self.switch.window_s))
            others = [t for t in TYPE_PRIOR if t != type_name]
            w = np.array([TYPE_PRIOR[t] for t in others])
            target = HDV_TYPES[others[int(own.choice(len(others), p=w / w.sum()))]]
            # a driver keeps its own gap and speed factors across the switch
            base = HDV_TYPES[type_name]
            switch_to = replace(target, ttc_s=target.ttc_s * kind.ttc_s / base.ttc_s,
                                lag_s=target.lag_s * kind.lag_s / base.lag_s)  # fmt: skip
        rule = "violator" if violator else self.rule
        return HdvDriver(kind, rng, params, rule=rule, switch_at_s=switch_at, switch_to=switch_to)

    def describe(self) -> dict[str, Any]:
        """The population as a JSON document (what results.json records)."""
        doc: dict[str, Any] = {"name": self.name, "summary": self.summary, "rule": self.rule,
                               "violators": self.violators}  # fmt: skip
        doc["mix"] = None if self.mix is None else dict(self.mix)
        doc["spread"] = None if self.spread is None else _plain(self.spread)
        doc["switch"] = None if self.switch is None else _plain(self.switch)
        doc["set_against"] = self.set_against
        return doc


def _plain(obj: Any) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in obj.__dict__.items()}


REAL_WORLD = (
    "Collisions against real junctions: crash rates of stop-controlled junctions are of "
    "the order of 1 per million entering vehicles (the Highway Safety Manual's safety "
    "performance functions, AASHTO 2010), so 100 cases of 8 vehicles would see none. "
    "Delay against the Highway Capacity Manual's all-way-stop levels of service "
    "(control delay up to 10 s: A, 15 s: B, 25 s: C). PET < 1 s is reported as measured: "
    "we know no published share for such a junction."
)

POPULATIONS: dict[str, Population] = {
    p.name: p
    for p in (
        Population(
            "lawful",
            "today's drivers: the game sets the pace, the right-of-way layer the turn",
            set_against="What every committed table before the populations drove.",
        ),
        Population(
            "paper",
            "the paper's one-step Bayesian game alone (the authors' simulator): no right of way",
            rule="game",
            set_against=(
                "The paper gives no all-human figure; its baselines collide 4-23 % below "
                "full penetration against such humans (its Table 2)."
            ),
        ),
        Population(
            "violators",
            "lawful drivers, a quarter of whom take the way whenever their own gap test says so",
            violators=0.25,
            set_against=(
                "A stress setting, not a measured share: failing to yield is the leading "
                "factor in crashes at stop-controlled junctions, but the share of drivers "
                "who do it is not well measured."
            ),
        ),
        Population(
            "heterogeneous",
            "lawful drivers, each with its own critical gap, lag, reaction time and speed",
            spread=Spread(),
            set_against="The spread's sources are in clients.humans.Spread.",
        ),
        Population(
            "aggressive-50",
            "lawful drivers, half of them aggressive (the planner's prior says 14 %)",
            mix=(
                ("aggressive", 0.5),
                ("normal", 0.5 * 0.41 / 0.86),
                ("conservative", 0.5 * 0.45 / 0.86),
            ),
            set_against="A type mix away from the planner's prior.",
        ),
        Population(
            "aggressive-100",
            "lawful drivers, every one aggressive",
            mix=(("aggressive", 1.0),),
            set_against="A type mix away from the planner's prior.",
        ),
        Population(
            "switching",
            "lawful drivers, half of whom change type once between 3 and 15 s",
            switch=Switch(),
            set_against="Tests the preference update's tracking.",
        ),
    )
}


def population(name_or_path: str) -> Population:
    """A named population (:data:`POPULATIONS`) or one read from a JSON file."""
    if name_or_path in POPULATIONS:
        return POPULATIONS[name_or_path]
    if name_or_path.endswith(".json"):
        file = pathlib.Path(name_or_path)
        try:
            stamp = file.stat().st_mtime_ns
        except OSError as exc:
            raise ValueError(f"population file {name_or_path}: {exc}") from exc
        return _read_once(str(file.resolve()), stamp)  # every trial of a run names it
    raise ValueError(
        f"unknown human population {name_or_path!r}: "
        f"one of {', '.join(POPULATIONS)} or a .json file"
    )


@functools.lru_cache(maxsize=32)
def _read_once(path: str, stamp: int) -> Population:
    """:func:`load_population` of ``path`` as it was at ``stamp`` (its mtime): read once
    per process however many trials name it, again once the file changes."""
    return load_population(path)


def load_population(path: str | pathlib.Path) -> Population:
    """A population file: ``{"name": ..., "summary": ..., "rule": "lawful"|"game",
    "violators": 0.25, "mix": {"aggressive": 0.5, ...}, "spread": {...} or true,
    "switch": {"share": 0.5, "window_s": [3, 15]}, "set_against": ...}`` (every key but
    the name optional)."""
    try:
        doc = json.loads(pathlib.Path(path).read_text())
        known = {"name", "summary", "rule", "violators", "mix", "spread", "switch", "set_against"}
        if not isinstance(doc, dict) or set(doc) - known:
            raise ValueError(f"keys must be among {', '.join(sorted(known))}")
        spread = {} if doc.get("spread") is True else doc.get("spread")
        switch = doc.get("switch")
        mix = doc.get("mix")
        return Population(
            name=str(doc["name"]),
            summary=str(doc.get("summary", "")),
            rule=str(doc.get("rule", "lawful")),
            violators=float(doc.get("violators", 0.0)),
            mix=None if mix is None else tuple((str(k), float(v)) for k, v in mix.items()),
            spread=Spread(**_tuples(spread)) if isinstance(spread, dict) else None,
            switch=None if switch is None else Switch(**_tuples(switch)),
            set_against=str(doc.get("set_against", "")),
        )
    except (OSError, KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ValueError(f"population file {path}: {exc}") from exc


def _tuples(doc: dict[str, Any]) -> dict[str, Any]:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in doc.items()}
