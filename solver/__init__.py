"""The Adaptive Potential Game, as pure math (numpy/scipy, no I/O but reading a map file).

Public names: the planner and its protocol, the map, the problem, the solver.  They are
loaded on first use (PEP 562), so that importing one light module of the package (say
``solver.planning`` for the planners' names) does not compile the game's kernels.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from solver.apg import APGPlanner, PlannerConfig
    from solver.geometry import IntersectionMap, default_map, load_map
    from solver.optimize import OptimizeResult, minimize, solve_multistart
    from solver.planning import Plan, Planner, VehicleSnapshot
    from solver.problem import Params, Problem, build_problem

_HOME = {
    "APGPlanner": "solver.apg",
    "PlannerConfig": "solver.apg",
    "IntersectionMap": "solver.geometry",
    "default_map": "solver.geometry",
    "load_map": "solver.geometry",
    "OptimizeResult": "solver.optimize",
    "minimize": "solver.optimize",
    "solve_multistart": "solver.optimize",
    "Plan": "solver.planning",
    "Planner": "solver.planning",
    "VehicleSnapshot": "solver.planning",
    "Params": "solver.problem",
    "Problem": "solver.problem",
    "build_problem": "solver.problem",
}

__all__ = [
    "APGPlanner",
    "IntersectionMap",
    "OptimizeResult",
    "Params",
    "Plan",
    "Planner",
    "PlannerConfig",
    "Problem",
    "VehicleSnapshot",
    "build_problem",
    "default_map",
    "load_map",
    "minimize",
    "solve_multistart",
]


def __getattr__(name: str) -> Any:
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module 'solver' has no attribute {name!r}")
    value = getattr(importlib.import_module(home), name)
    globals()[name] = value
    return value
