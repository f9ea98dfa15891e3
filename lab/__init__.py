"""The paper's experiments in the closed-loop simulator.  Above the vehicles
(``clients``) and the solver; below the command.

``trial`` (one case run with one method: the one trial runner, and the one loop over
cases), ``report`` (the one report writer: cells, tables, files, plots), ``ablation``
(Table 1), ``compare`` (Table 2, against the baselines), ``replay`` (one case drawn),
``failures`` (how failed cases failed), ``verify`` (committed cases still replay),
``changes`` (two runs of one experiment, paired by case), ``field`` (the paper's
field-test scenarios, run per planner and over compliance), ``stats`` (the intervals and
paired tests the tables quote) and ``numerics`` (the reference arithmetic the
committed results are run in, so they replay on any machine).
"""

__all__ = [
    "ablation",
    "changes",
    "compare",
    "failures",
    "field",
    "numerics",
    "replay",
    "report",
    "stats",
    "trial",
    "verify",
]
