"""The paper's experiments in the closed-loop simulator.  Above the vehicles
(``clients``) and the solver; below the command.

``trial`` (one case run with one method: the one trial runner, and the one loop over
cases), ``report`` (the one report writer: cells, tables, files, plots), ``ablation``
(Table 1), ``compare`` (Table 2, against the baselines), ``replay`` (one case drawn),
``failures`` (how failed cases failed) and ``verify`` (committed cases still replay).
"""

__all__ = ["ablation", "compare", "failures", "replay", "report", "trial", "verify"]
