"""Experiment tooling: seed grids with checkpoints and resume (``compare``), pooled statistics over tasks
(``aggregate``) and the reference's own training loop beside ours (``reference_loop``).

Not imported by the algorithm; those three modules are commands (``python -m sb3_tdmpc_pc2.experiments.compare``,
or the console script ``tdmpcpc2-compare``). ``compare``'s parts: one run with its checkpoints (``run``), the Ray
and local backends (``backends``), the progress lines (``progress``), the zoo configs of ``--algos``
(``configs``), the evaluation tables (``evaluations``), rliable's interval estimates (``statistics``) and the
report (``report``).
"""
