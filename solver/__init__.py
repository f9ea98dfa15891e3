"""The Adaptive Potential Game, as pure math (numpy/scipy, no I/O but reading a map file).

Public names: the planner and its protocol, the map, the problem, the solver.
"""

from solver.apg import APGPlanner, PlannerConfig
from solver.geometry import IntersectionMap, default_map, load_map
from solver.optimize import OptimizeResult, minimize, solve_multistart
from solver.planning import Plan, Planner, VehicleSnapshot
from solver.problem import Params, Problem, build_problem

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
