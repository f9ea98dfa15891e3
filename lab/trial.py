"""One trial, the unit of work of every experiment: a case (penetration rate, seed) run
in the closed loop with one method and one human model, and what it measured.

:func:`run_trial` is a pure function of its :class:`Trial`: case ``s`` at rate ``p`` is
``sample_scenario(s, penetration=p)`` on the default map with drivers seeded by ``s``,
and the solver stops on its iteration cap alone (no wall clock), so a trial gives the
same result in any process and on any executor (DESIGN.md, section 6).  The ablation,
the comparison, the replay, the failure analysis and ``apg experiment verify`` all run
their cases through it; :func:`map_cases` is the one loop over many.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any, TypeVar

import numpy as np

from clients.drivers import DriverParams
from clients.humans import population
from clients.scenario import Scenario
from clients.scenario import demand as parse_demand
from clients.sensing import sensing
from clients.world import RunResult, drivers_for, run_closed_loop
from solver.advice import AdviceConfig
from solver.apg import FOLLOWS
from solver.geometry import IntersectionMap, default_map
from solver.planning import METHODS, Planner, make_planner

__all__ = [
    "CAV_LAYERS",
    "NO_RSU",
    "RATES",
    "SIMS",
    "Conditions",
    "Replay",
    "Trial",
    "TrialResult",
    "map_cases",
    "replay",
    "run_trial",
]

T = TypeVar("T")
R = TypeVar("R")

RATES = (0.375, 0.5, 0.625, 0.75, 0.875, 1.0)  # the paper's penetration rates
NO_RSU = "none"  # the method of a trial run with no RSU at all
CAV_LAYERS = ("guarded", "rsu-only")  # a CAV's own safety layer, or the RSU's advice alone


@dataclass(frozen=True)
class Conditions:
    """The world a table runs in, beside its method and cases: who the humans are
    (:mod:`clients.humans`), what the RSU sees and how its advice travels
    (:mod:`clients.sensing`), whether CAVs keep their own safety layer
    (:data:`CAV_LAYERS`), how much traffic there is (:func:`clients.scenario.demand`),
    and which follow distance the APG's plans keep (``fixed`` or ``rss``,
    :data:`solver.apg.FOLLOWS`; the baselines keep their own).  The defaults are what
    every committed table ran."""

    humans: str = "lawful"
    sensing: str = "perfect"
    cavs: str = "guarded"
    demand: str = "8"
    follow: str = "fixed"
    sim: str = "builtin"  # the world: the project's simulator, or SUMO (lab.sumo_trial)

    def __post_init__(self) -> None:
        if self.sim not in SIMS:
            raise ValueError(f"sim must be one of {', '.join(SIMS)}, not {self.sim!r}")
        if self.sim == "sumo" and (self.humans, self.sensing, self.cavs) != (
            "lawful",
            "perfect",
            "guarded",
        ):
            raise ValueError("with --sim sumo the humans are SUMO's, the RSU sees them as "
                             "they are and the CAVs keep SUMO's safe following: --humans, "
                             "--sensing and --cavs keep their defaults")  # fmt: skip
        population(self.humans)  # fails here, not in a worker, on an unknown name
        sensing(self.sensing)
        if self.cavs not in CAV_LAYERS:
            raise ValueError(f"cavs must be one of {', '.join(CAV_LAYERS)}, not {self.cavs!r}")
        if self.follow not in FOLLOWS:
            raise ValueError(f"follow must be one of {', '.join(FOLLOWS)}, not {self.follow!r}")
        object.__setattr__(self, "demand", parse_demand(self.demand).name)  # one spelling

    @classmethod
    def of(cls, doc: dict[str, Any]) -> Conditions:
        """The conditions a results document (or its JSON) records; defaults for what
        it does not name (a run from before they existed)."""
        return cls(**{k: str(doc[k]) for k in FIELDS if doc.get(k)})

    def header(self) -> dict[str, str]:
        return {k: getattr(self, k) for k in FIELDS}

    def apply(self, trial: Trial) -> Trial:
        return replace(trial, humans=self.humans, sensing=self.sensing, cavs=self.cavs,
                       demand=self.demand, follow=self.follow, sim=self.sim)  # fmt: skip


FIELDS = ("humans", "sensing", "cavs", "demand", "follow", "sim")  # Conditions' and Trial's
SIMS = ("builtin", "sumo")  # the project's closed-loop simulator, or SUMO's humans


@dataclass(frozen=True)
class Trial:
    """What a trial runs: the method (one of ``solver.planning.METHODS``, or
    :data:`NO_RSU`) with its keyword ``options`` (the APG's ``use_shapley``, ``use_bp``),
    the case (CAV share ``penetration``, ``case_seed``), the human model's numbers, the
    human population, the sensing profile and the CAVs' own safety layer.  Under a
    profile with a deadline a trial depends on how fast this machine solves: it
    replays exactly only without one."""

    method: str
    penetration: float
    case_seed: int
    options: tuple[tuple[str, Any], ...] = ()  # (name, value) pairs, kept sorted
    human: DriverParams = field(default_factory=DriverParams)
    humans: str = "lawful"  # the human population (clients.humans), a name or a .json file
    sensing: str = "perfect"  # what the RSU sees and how advice travels (clients.sensing)
    cavs: str = "guarded"  # "guarded": CAVs cap advice by their own ACC; "rsu-only": none
    demand: str = "8"  # vehicles at once, or a flow (clients.scenario.demand)
    follow: str = "fixed"  # the APG's follow distance (solver.apg.FOLLOWS)
    sim: str = "builtin"  # the world: "builtin" or "sumo" (lab.sumo_trial)
    human_guard: bool = True  # the decision step's human guard (solver.advice.human_guard)

    def __post_init__(self) -> None:
        if self.method not in (*METHODS, NO_RSU):
            raise ValueError(f"method must be one of {', '.join(METHODS)} or {NO_RSU!r}")
        checked = Conditions(self.humans, self.sensing, self.cavs, self.demand, self.follow,
                             self.sim)  # fmt: skip
        object.__setattr__(self, "demand", checked.demand)
        object.__setattr__(self, "options", tuple(sorted(self.options)))

    def option(self, name: str) -> Any:
        """The planner option ``name`` this trial sets (a ``KeyError`` if it sets none)."""
        return dict(self.options)[name]

    def planner(self, imap: IntersectionMap) -> Planner | None:
        """The trial's planner on ``imap`` (None: no RSU)."""
        if self.method == NO_RSU:
            return None
        follow = {"follow": self.follow} if self.method == "apg" and self.follow != "fixed" else {}
        return make_planner(self.method, imap, **dict(self.options), **follow)


@dataclass(frozen=True)
class Replay:
    """A run with its traces, to draw or explain: the map, the case, what the run
    recorded, the method's name and the human model it ran with."""

    imap: IntersectionMap
    scenario: Scenario
    result: RunResult
    planner: str  # one of solver.planning.METHODS, or "none"
    human: DriverParams = field(default_factory=DriverParams)


@dataclass(frozen=True)
class TrialResult:
    """What one trial measured: every figure a table or a plot reads of a case."""

    trial: Trial
    success: bool  # no collision, every vehicle out of the box within the time limit
    collided: bool
    cleared: bool
    mean_delay_s: float  # over the case's vehicles; NaN when not cleared
    pet_s: tuple[float, ...]  # post-encroachment time per conflict event [s]
    cav_rms_jerk: float  # the CAVs' RMS jerk [m/s^3]; NaN without CAVs
    rsu_ticks: int = 0  # ticks the RSU advised anyone
    fallback_ticks: int = 0  # of those, ticks of braking fallback (refused, or no plan)
    overrun_ticks: int = 0  # ticks whose solve missed the sensing profile's deadline
    throughput_vph: float = float("nan")  # vehicles out of the box per hour of the run

    @property
    def penetration(self) -> float:
        return self.trial.penetration

    @property
    def min_pet_s(self) -> float:
        return min(self.pet_s, default=float("nan"))


def replay(trial: Trial, planner: Planner | None = None) -> Replay:
    """Run ``trial`` in the closed loop and keep its traces; ``planner``: the trial's
    own planner wrapped (a diagnostics recorder), default the trial's planner."""
    imap = default_map()
    humans = population(trial.humans)
    wanted = parse_demand(trial.demand)
    scenario = humans.retype(wanted.scenario(imap, trial.case_seed, trial.penetration))
    drivers = drivers_for(scenario, trial.case_seed, human=trial.human, humans=humans,
                          cavs_guarded=trial.cavs == "guarded")  # fmt: skip
    planner = trial.planner(imap) if planner is None else planner
    result = run_closed_loop(imap, scenario, planner, drivers, sensing=sensing(trial.sensing),
                             time_limit_s=wanted.time_limit_s,
                             advice_config=AdviceConfig(human_guard=trial.human_guard))  # fmt: skip
    return Replay(imap, scenario, result, trial.method, trial.human)


def _cav_rms_jerk(run: Replay) -> float:
    cav = np.array([v.kind == "cav" for v in run.scenario.vehicles])
    res = run.result
    jerk = np.diff(res.a_mps2[:, cav], axis=0) / np.diff(res.times)[:, None]
    return float(np.sqrt(np.mean(jerk**2))) if jerk.size else float("nan")


def run_trial(trial: Trial) -> TrialResult:
    """Run ``trial`` and measure it (a worker's unit of work): in the project's closed
    loop, or with ``sim`` "sumo" among SUMO's humans (:mod:`lab.sumo_trial`)."""
    if trial.sim == "sumo":
        from lab.sumo_trial import run_sumo_trial

        return run_sumo_trial(trial)
    run = replay(trial)
    res = run.result
    return TrialResult(trial, res.success, res.collided, res.cleared, res.mean_delay_s,
                       tuple(e.pet_s for e in res.pet), _cav_rms_jerk(run), res.rsu_ticks,
                       res.fallback_ticks, res.overrun_ticks, res.throughput_vph)  # fmt: skip


def map_cases(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    workers: int = 1,
    progress: Callable[[], None] | None = None,
    chunksize: int = 2,
    scheduler: str | None = None,
) -> list[R]:
    """``[fn(t) for t in tasks]``, in ``workers`` processes when more than one, in
    order; ``progress()`` after each (the experiments' one loop over their cases).
    With a ``scheduler`` (``"local"``: a LocalCluster of ``workers`` processes, or a
    cluster's address) on dask.distributed instead (:mod:`lab.sweep`).  Inside
    :func:`lab.journal.using`, the tasks the journal holds are not run again, and each
    new result is recorded as it comes back."""
    from lab import journal as journals

    journal = journals.active()
    if journal is None:
        return list(_results(fn, tasks, workers, progress, chunksize, scheduler))
    keys = [journal.key(t) for t in tasks]
    todo = [k for k, key in enumerate(keys) if key not in journal.done]
    journal.reused += len(tasks) - len(todo)
    if progress is not None:
        for _ in range(len(tasks) - len(todo)):
            progress()
    fresh = _results(fn, [tasks[k] for k in todo], workers, progress, chunksize, scheduler)
    for k, result in zip(todo, fresh, strict=True):
        journal.record(keys[k], result)
    return [journal.done[key] for key in keys]


def _results(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    workers: int,
    progress: Callable[[], None] | None,
    chunksize: int,
    scheduler: str | None,
) -> Iterator[R]:
    """The results of ``fn`` over ``tasks`` in order, each as soon as it is in."""
    if scheduler is not None:
        from lab.sweep import dask_map

        yield from dask_map(fn, tasks, scheduler, workers, progress)
        return
    if workers <= 1:
        for task in tasks:
            yield _counted(fn(task), progress)
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for r in pool.map(fn, tasks, chunksize=chunksize):
            yield _counted(r, progress)


def _counted(result: R, progress: Callable[[], None] | None) -> R:
    if progress is not None:
        progress()
    return result
