"""Scenarios: seeded sampling with the paper's distributions (section 5.1), Poisson
arrivals (:func:`sample_flow`), and scenario files (:func:`load_scenario`).

Each vehicle starts 30-50 m upstream of its stop line at 6-10 m/s on a random route.
Vehicles sharing an inbound lane are spawned with a physically valid gap: at least the
minimum following gap plus the distance the follower needs to shed its speed excess
over the leader at a comfortable deceleration.  More than 16 vehicles do not fit that
20 m of eight lanes at such gaps: they are drawn over the whole approach, 30-70 m.
A flow is vehicles arriving over time at the start of their approach (70 m before the
stop line), each with its arrival time; the world lets it in when its lane has room
(:class:`clients.world.World`).  Every case replays from its seed.
"""

from __future__ import annotations

import json
import math
import pathlib
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from clients.drivers import HDV_TYPES, TYPE_PRIOR
from solver.geometry import IntersectionMap

__all__ = [
    "DENSE_UPSTREAM_M",
    "Demand",
    "Scenario",
    "ScenarioVehicle",
    "demand",
    "load_scenario",
    "safe_gap_m",
    "sample_flow",
    "sample_scenario",
]

MIN_GAP_M = 6.0  # [m] the least centre gap between two vehicles of a lane
SHED_DECEL_MPS2 = 3.0  # [m/s^2] the comfortable braking a follower's speed excess may need
PAPER_UPSTREAM_M = (30.0, 50.0)  # [m] before the stop line: the paper's section 5.1
DENSE_UPSTREAM_M = (30.0, 70.0)  # the whole approach, for more than 16 vehicles


@dataclass(frozen=True)
class ScenarioVehicle:
    vehicle_id: str
    kind: str  # "cav" | "hdv" | "chdv"
    path_index: int
    s_m: float  # [m] arc length on the path
    v_mps: float  # [m/s]
    driver_type: str = ""  # a human driver's type (clients.drivers.HDV_TYPES); "" for CAVs
    # a connected human's probability of following its advisories (ConnectedHdvDriver);
    # None: the runner's own (clients.world.drivers_for's compliance)
    compliance: float | None = None
    # [s] when the vehicle arrives at ``s_m`` (a flow's); 0: there from the start
    arrive_s: float = 0.0


@dataclass(frozen=True)
class Scenario:
    seed: int
    vehicles: tuple[ScenarioVehicle, ...]


def sample_scenario(
    imap: IntersectionMap,
    seed: int,
    n_vehicles: int = 8,
    *,
    upstream_m: tuple[float, float] | None = None,
    speed_mps: tuple[float, float] = (6.0, 10.0),
    min_gap_m: float = MIN_GAP_M,
    decel_mps2: float = SHED_DECEL_MPS2,
    kinds: tuple[str, ...] | None = None,
    penetration: float | None = None,
    max_tries: int = 10_000,
) -> Scenario:
    """Draw a case from ``numpy.random.default_rng(seed)``; ``kinds`` default all CAV.

    With ``penetration`` (share of CAVs), ``round(penetration * n)`` vehicles drawn at
    random are CAVs and the rest human drivers whose types are drawn with
    ``clients.drivers.TYPE_PRIOR``, from a second stream of the same seed: the positions
    and speeds of a seed are the same at every penetration rate.  ``upstream_m``: where
    they start, before their stop lines (default the paper's 30-50 m, and
    :data:`DENSE_UPSTREAM_M` for more than 16 vehicles).
    """
    if upstream_m is None:
        upstream_m = PAPER_UPSTREAM_M if n_vehicles <= 16 else DENSE_UPSTREAM_M
    rng = np.random.default_rng(seed)
    types: tuple[str, ...] = ("",) * n_vehicles
    if penetration is not None:
        if kinds is not None or not 0.0 <= penetration <= 1.0:
            raise ValueError("give either kinds or a penetration rate in [0, 1]")
        kinds, types = _mixed(np.random.default_rng([seed, 1]), n_vehicles, penetration)
    kinds = kinds or ("cav",) * n_vehicles
    if len(kinds) != n_vehicles:
        raise ValueError("kinds must name every vehicle")
    paths = imap.paths
    lanes = [(p.entry, p.lane_in) for p in paths]
    placed: list[tuple[int, float, float]] = []  # (route, s, v)

    def fits(route: int, s: float, v: float) -> bool:
        for r2, s2, v2 in placed:
            if lanes[r2] != lanes[route]:
                continue
            (s_l, v_l), (s_f, v_f) = ((s, v), (s2, v2)) if s >= s2 else ((s2, v2), (s, v))
            if s_l - s_f < safe_gap_m(v_f, v_l, min_gap_m, decel_mps2):
                return False
        return True

    # vehicle by vehicle, each drawn until it fits the ones already placed in its lane
    for _ in range(n_vehicles):
        for _ in range(max_tries):
            route = int(rng.integers(0, len(paths)))
            s = paths[route].stop_line_s - float(rng.uniform(*upstream_m))
            v = float(rng.uniform(*speed_mps))
            if fits(route, s, v):
                placed.append((route, s, v))
                break
        else:
            raise RuntimeError(f"no valid placement after {max_tries} draws (seed {seed})")
    vehicles = tuple(
        ScenarioVehicle(f"v{k}", kinds[k], r, s, v, types[k]) for k, (r, s, v) in enumerate(placed)
    )
    return Scenario(seed=seed, vehicles=vehicles)


def safe_gap_m(
    v_follower: Any,
    v_leader: Any,
    min_gap_m: float = MIN_GAP_M,
    decel_mps2: float = SHED_DECEL_MPS2,
) -> Any:
    """The centre gap [m] a follower at ``v_follower`` needs behind a leader at
    ``v_leader`` [m/s] (scalars or arrays): ``min_gap_m`` plus the distance it takes to
    shed its speed excess at ``decel_mps2``.  Where the sampler places vehicles of a
    lane, and where the world lets a flow's arrival in."""
    return min_gap_m + np.maximum(v_follower**2 - v_leader**2, 0.0) / (2 * decel_mps2)


def sample_flow(
    imap: IntersectionMap,
    seed: int,
    flow_vph: float,
    duration_s: float = 120.0,
    *,
    penetration: float | None = None,
    speed_mps: tuple[float, float] = (6.0, 10.0),
) -> Scenario:
    """Poisson arrivals: on each approach, vehicles at ``flow_vph`` [veh/h] for
    ``duration_s``, each on a route of its approach drawn uniformly and at a speed drawn
    from ``speed_mps``, arriving at the start of its path (its ``arrive_s``).  Kinds and
    types as :func:`sample_scenario`'s, from their own stream of the seed; arrivals in
    time order, named ``v0, v1, ...``."""
    if not (flow_vph > 0 and duration_s > 0):
        raise ValueError("a flow needs a positive rate and duration")
    rng = np.random.default_rng([seed, 9])
    paths = imap.paths
    legs = sorted({p.entry for p in paths})
    drawn: list[tuple[float, int, float]] = []  # (arrival, route, speed)
    for leg in legs:
        routes = [k for k, p in enumerate(paths) if p.entry == leg]
        t = float(rng.exponential(3600.0 / flow_vph))
        while t < duration_s:
            route = routes[int(rng.integers(0, len(routes)))]
            drawn.append((t, route, float(rng.uniform(*speed_mps))))
            t += float(rng.exponential(3600.0 / flow_vph))
    drawn.sort()
    n = len(drawn)
    kinds, types = ("cav",) * n, ("",) * n
    if penetration is not None:
        if not 0.0 <= penetration <= 1.0:
            raise ValueError("a penetration rate is in [0, 1]")
        kinds, types = _mixed(np.random.default_rng([seed, 1]), n, penetration)
    vehicles = tuple(
        ScenarioVehicle(f"v{k}", kinds[k], r, 0.0, v, types[k], arrive_s=t)
        for k, (t, r, v) in enumerate(drawn)
    )
    return Scenario(seed=seed, vehicles=vehicles)


@dataclass(frozen=True)
class Demand:
    """How much traffic a case has: ``vehicles`` there at once (the paper's 8 by
    default), or a Poisson flow of ``flow_vph`` per approach for ``duration_s``."""

    vehicles: int = 8
    flow_vph: float = 0.0  # [veh/h] per approach; 0: the vehicles are there at once
    duration_s: float = 120.0

    def __post_init__(self) -> None:
        if self.flow_vph < 0 or self.duration_s <= 0 or not 1 <= self.vehicles <= 64:
            raise ValueError("a demand is 1-64 vehicles, or a positive flow and duration")

    @property
    def name(self) -> str:
        """As :func:`demand` reads it: ``"8"``, ``"600vph"``, ``"600vph/180s"``."""
        if not self.flow_vph:
            return str(self.vehicles)
        tail = "" if self.duration_s == 120.0 else f"/{self.duration_s:g}s"
        return f"{self.flow_vph:g}vph{tail}"

    @property
    def time_limit_s(self) -> float:
        """A run's limit: 40 s for vehicles there at once, a flow's duration plus 60 s."""
        return self.duration_s + 60.0 if self.flow_vph else 40.0

    def scenario(self, imap: IntersectionMap, seed: int, penetration: float | None) -> Scenario:
        """Case ``seed`` of this demand at CAV share ``penetration``."""
        if self.flow_vph:
            return sample_flow(imap, seed, self.flow_vph, self.duration_s, penetration=penetration)
        return sample_scenario(imap, seed, self.vehicles, penetration=penetration)


def demand(text: str | int) -> Demand:
    """A demand by name: ``"16"`` (vehicles at once), ``"600vph"`` (a flow per approach
    over 120 s) or ``"600vph/180s"``; a ``ValueError`` that says so otherwise."""
    word = str(text).strip().lower()
    try:
        if "vph" not in word:
            return Demand(vehicles=int(word))
        rate, _, rest = word.partition("vph")
        duration = float(rest.removeprefix("/").removesuffix("s")) if rest else 120.0
        return Demand(flow_vph=float(rate), duration_s=duration)
    except ValueError as exc:
        raise ValueError(
            f"demand {text!r}: give a number of vehicles (8, 12, 16, 24) or a flow per "
            f"approach such as 600vph or 600vph/180s ({exc})"
        ) from exc


def _mixed(
    rng: np.random.Generator, n: int, penetration: float
) -> tuple[tuple[str, ...], tuple[str, ...]]:
    cav = set(rng.choice(n, size=round(penetration * n), replace=False).tolist())
    names = list(TYPE_PRIOR)
    weights = np.array([TYPE_PRIOR[k] for k in names])
    drawn = rng.choice(len(names), size=n, p=weights / weights.sum())
    kinds = tuple("cav" if k in cav else "hdv" for k in range(n))
    types = tuple("" if k in cav else names[int(drawn[k])] for k in range(n))
    return kinds, types


def load_scenario(imap: IntersectionMap, path: str | pathlib.Path) -> Scenario:
    """A scenario file: ``{"seed": 0, "vehicles": [{"vehicle_id": "v0", "kind": "cav",
    "entry": "S", "exit": "N", "distance_m": 40, "v_mps": 8, "driver_type": ""}, ...]}``
    — ``distance_m`` before the stop line (or ``s_m``, the arc length on the route); a
    ``"chdv"`` may set its ``"compliance"`` in [0, 1].  Other keys (a ``"description"``)
    are not read."""
    try:
        doc = json.loads(pathlib.Path(path).read_text())
        rows: Iterable[dict[str, Any]] = doc["vehicles"]
        vehicles = []
        for row in rows:
            route = imap.route_index(row["entry"], row["exit"])
            line = imap.paths[route].stop_line_s
            s = float(row["s_m"]) if "s_m" in row else line - float(row["distance_m"])
            kind = row.get("kind", "cav")
            if kind not in ("cav", "hdv", "chdv"):
                raise ValueError(f"kind must be cav, hdv or chdv, not {kind!r}")
            v = float(row["v_mps"])
            if not (math.isfinite(s) and math.isfinite(v) and v >= 0):
                raise ValueError(f"vehicle {row.get('vehicle_id')}: bad position or speed")
            driver = row.get("driver_type", "" if kind == "cav" else "normal")
            if driver and driver not in HDV_TYPES:
                raise ValueError(f"driver_type must be one of {', '.join(HDV_TYPES)}")
            comply = row.get("compliance")
            if comply is not None and (kind != "chdv" or not 0.0 <= float(comply) <= 1.0):
                raise ValueError("compliance is a chdv's, in [0, 1]")
            vehicles.append(ScenarioVehicle(str(row["vehicle_id"]), kind, route, s, v, driver,
                                            None if comply is None else float(comply)))  # fmt: skip
        return Scenario(int(doc.get("seed", 0)), tuple(vehicles))
    except (OSError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"scenario file {path}: {exc}") from exc
