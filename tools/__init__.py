"""Developer scripts kept out of the installed packages: the generators of ``envs``' package data
(``extract_h1hand_figures``, ``extract_h1hand_hulls``), scene renders and the environment benchmarks.
Run from the repository root, e.g. ``python -m tools.benchmark_dmc``.
"""
