"""The solvers of one tick, shaped like ``scipy.optimize``.

:func:`minimize` takes a problem, a start, ``method=``, ``options=`` and ``callback=``
and returns a frozen :class:`OptimizeResult`; :func:`solve_multistart` runs one method
from several named starts and keeps the best.  One module per method, each with its
typed options (an unknown key raises ``ValueError``):

* ``"projected-newton"`` (the default, :class:`ProjectedNewtonOptions`): the paper's
  solver (Eqs. 15-18), a bounded, projected Newton method on the penalised potential,
  with the paper's BFGS as ``options={"hessian": "bfgs"}``;
* ``"slsqp"`` (:class:`SlsqpOptions`): scipy's SLSQP with the constraints as hard
  inequalities, the baseline and oracle.
"""

from solver.optimize._minimize import DEFAULT_METHOD, METHODS, minimize, solve_multistart
from solver.optimize._projected_newton import ProjectedNewtonOptions
from solver.optimize._result import STATUS, OptimizeResult
from solver.optimize._slsqp import SlsqpOptions

__all__ = [
    "DEFAULT_METHOD",
    "METHODS",
    "STATUS",
    "OptimizeResult",
    "ProjectedNewtonOptions",
    "SlsqpOptions",
    "minimize",
    "solve_multistart",
]
