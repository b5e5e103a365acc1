"""Experiment tooling: seed grids with checkpoints and resume (``compare``), pooled statistics over tasks
(``aggregate``) and the reference's own training loop beside ours (``reference_loop``).

Not imported by the algorithm; each module is a command (``python -m sb3_tdmpc_pc2.experiments.compare``,
or the console script ``tdmpcpc2-compare``).
"""
