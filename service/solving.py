"""The planner's process under its former name: use :mod:`service.worker`.

Kept only while files outside the daemon's change still name it (pyproject.toml's
import contract, tests/test_decision_step.py); delete it once they name
``service.worker``.
"""

from service.worker import PlannerFactory, ProcessSolver, Solver, ThreadSolver, warm_up

__all__ = ["PlannerFactory", "ProcessSolver", "Solver", "ThreadSolver", "warm_up"]
