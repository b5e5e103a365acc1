"""``python -m sb3_tdmpc_pc2.benchmarks``: the benchmark's command line (:mod:`sb3_tdmpc_pc2.benchmarks.benchmark`)."""

from sb3_tdmpc_pc2.benchmarks.benchmark import cli

cli()
