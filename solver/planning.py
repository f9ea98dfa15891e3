"""The planners' contract: what a tick gives a planner, what it gives back, and the
registry of the methods by name.

Shared by the APG (:mod:`solver.apg`), the baselines (:mod:`solver.baselines`), the
decision step (:mod:`solver.advice`), the RSU's ticker and the simulator, so that none
of them reaches into another's module for it.  ``METHODS`` is what the daemon's
settings, the experiments and the benchmarks derive their choices from.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from solver.geometry import IntersectionMap
    from solver.optimize import OptimizeResult

__all__ = [
    "KINDS",
    "METHODS",
    "Plan",
    "Planner",
    "VehicleSnapshot",
    "make_planner",
    "snapshot_ids",
]

KINDS = ("cav", "hdv", "chdv")

# the APG and the baselines, in the order of the paper's Table 2 (plus FCFS): name ->
# (module, class), imported when first built so that naming a method costs nothing
_CLASSES: dict[str, tuple[str, str]] = {
    "apg": ("solver.apg", "APGPlanner"),
    "fcfs": ("solver.baselines.fcfs", "FcfsPlanner"),
    "pidm": ("solver.baselines.pidm", "PidmPlanner"),
    "idfst": ("solver.baselines.idfst", "IdfstPlanner"),
    "cgame": ("solver.baselines.cgame", "CgamePlanner"),
    "mcts": ("solver.baselines.mcts", "MctsPlanner"),
    "tsc": ("solver.baselines.tsc", "TscPlanner"),
    "mapf": ("solver.baselines.mapf", "MapfPlanner"),
}
METHODS: tuple[str, ...] = tuple(_CLASSES)


@dataclass(frozen=True)
class VehicleSnapshot:
    """What the RSU knows of one vehicle at a tick, already map-matched to a path.

    ``seq`` is the sequence number of the state it was made from (the RSU's advisory
    names it, so a vehicle can tell how fresh the advice is); None in the simulator."""

    vehicle_id: str
    kind: str  # "cav" | "hdv" | "chdv"
    path_index: int
    s_m: float  # arc length along the path [m]
    v_mps: float  # speed [m/s]
    a_mps2: float = float("nan")  # reported acceleration [m/s^2], NaN if unknown
    seq: int | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        if not (np.isfinite(self.s_m) and np.isfinite(self.v_mps)):
            raise ValueError(f"vehicle {self.vehicle_id}: state must be finite")


@dataclass(frozen=True)
class Plan:
    """One tick's outcome, rows in the order of ``vehicle_ids``.

    ``accel`` (N, T) [m/s^2]: the plan, T steps of ``dt_s`` [s]; row i's first step is
    CAV i's command and, for an HDV, its estimated action.  ``s_m``/``v_mps`` (N, T):
    planned arc length and speed at the step ends.  ``shapley`` (N,) Shapley values of
    the risk game on this plan, ``weight`` (N,) their raw normalisation (null player ->
    0), ``phi`` (N,) the weights this plan was solved with, ``alpha`` (N, 3) / ``beta``
    (N,) the preferences used.
    """

    tick: int
    t_s: float
    vehicle_ids: tuple[str, ...]
    kinds: tuple[str, ...]
    accel: np.ndarray
    s_m: np.ndarray
    v_mps: np.ndarray
    phi: np.ndarray
    shapley: np.ndarray
    weight: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    result: OptimizeResult
    n_zone_pairs: int
    n_follow_pairs: int
    elapsed_s: float
    dt_s: float

    @property
    def first_accel(self) -> np.ndarray:
        return self.accel[:, 0] if self.accel.size else np.zeros(0)

    def row(self, vehicle_id: str) -> int:
        return self.vehicle_ids.index(vehicle_id)


@runtime_checkable
class Planner(Protocol):
    """What the service's ticker and the simulator call; every method implements it."""

    def plan(
        self, vehicles: Sequence[VehicleSnapshot], t_s: float, deadline_s: float | None = None
    ) -> Plan:
        """The tick's plan; ``deadline_s`` (``time.monotonic()`` seconds), when given, is
        when it must be back: a planner that can stop early does, one that cannot ignores
        it."""
        ...

    def reset(self) -> None: ...


def snapshot_ids(vehicles: Sequence[VehicleSnapshot]) -> tuple[str, ...]:
    """The vehicle ids of a tick's snapshot, in order; a ``ValueError`` when one repeats
    (every planner refuses such a snapshot the same way)."""
    ids = tuple(v.vehicle_id for v in vehicles)
    if len(set(ids)) != len(ids):
        raise ValueError("duplicate vehicle ids in snapshot")
    return ids


def make_planner(name: str, imap: IntersectionMap, **options: Any) -> Planner:
    """The planner called ``name`` (one of :data:`METHODS`) on ``imap``."""
    if name not in _CLASSES:
        raise ValueError(f"unknown planner {name!r}; one of {', '.join(METHODS)}")
    module, cls = _CLASSES[name]
    planner: Planner = getattr(importlib.import_module(module), cls)(imap, **options)
    return planner
