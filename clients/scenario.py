"""Seeded scenario sampling with the paper's distributions (section 5.1).

Each vehicle starts 30-50 m upstream of its stop line at 6-10 m/s on a random route.
Vehicles sharing an inbound lane are spawned with a physically valid gap: at least the
minimum following gap plus the distance the follower needs to shed its speed excess
over the leader at a comfortable deceleration.  Every case replays from its seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.geometry import IntersectionMap

__all__ = ["Scenario", "ScenarioVehicle", "sample_scenario"]


@dataclass(frozen=True)
class ScenarioVehicle:
    vehicle_id: str
    kind: str  # "cav" | "hdv" | "chdv"
    path_index: int
    s_m: float  # [m] arc length on the path
    v_mps: float  # [m/s]


@dataclass(frozen=True)
class Scenario:
    seed: int
    vehicles: tuple[ScenarioVehicle, ...]


def sample_scenario(
    imap: IntersectionMap,
    seed: int,
    n_vehicles: int = 8,
    *,
    upstream_m: tuple[float, float] = (30.0, 50.0),
    speed_mps: tuple[float, float] = (6.0, 10.0),
    min_gap_m: float = 6.0,
    decel_mps2: float = 3.0,
    kinds: tuple[str, ...] | None = None,
    max_tries: int = 10_000,
) -> Scenario:
    """Draw a case from ``numpy.random.default_rng(seed)``; ``kinds`` default all CAV."""
    rng = np.random.default_rng(seed)
    kinds = kinds or ("cav",) * n_vehicles
    if len(kinds) != n_vehicles:
        raise ValueError("kinds must name every vehicle")
    paths = imap.paths
    lane_key = np.array([hash((p.entry, p.lane_in)) for p in paths])
    for _ in range(max_tries):
        route = rng.integers(0, len(paths), n_vehicles)
        up = rng.uniform(*upstream_m, n_vehicles)
        v = rng.uniform(*speed_mps, n_vehicles)
        s = np.array([paths[r].stop_line_s for r in route]) - up
        ok = True
        key = lane_key[route]
        for k in np.unique(key):
            idx = np.flatnonzero(key == k)
            order = idx[np.argsort(-s[idx])]  # leader first
            lead, fol = order[:-1], order[1:]
            need = min_gap_m + np.maximum(v[fol] ** 2 - v[lead] ** 2, 0.0) / (2 * decel_mps2)
            if np.any(s[lead] - s[fol] < need):
                ok = False
                break
        if ok:
            vehicles = tuple(
                ScenarioVehicle(f"v{k}", kinds[k], int(route[k]), float(s[k]), float(v[k]))
                for k in range(n_vehicles)
            )
            return Scenario(seed=seed, vehicles=vehicles)
    raise RuntimeError(f"no valid scenario after {max_tries} draws (seed {seed})")
