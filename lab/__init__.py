"""The paper's experiments in the closed-loop simulator: the ablation (Table 1), the
comparison with the baselines (Table 2), one case replayed and drawn, and how each
failed case failed.  Above the vehicles (``clients``) and the solver; below the command.
"""
