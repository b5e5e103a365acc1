"""Deprecated alias of :mod:`sb3_tdmpc_pc2.benchmarks.benchmark`, kept for one release: the module moved in the
package layout of 0.2.0 (see the CHANGELOG). ``python -m sb3_tdmpc_pc2.benchmark`` still runs it."""

import warnings

from sb3_tdmpc_pc2.benchmarks.benchmark import *  # noqa: F403  (the old import path keeps working)
from sb3_tdmpc_pc2.benchmarks.benchmark import cli

warnings.warn(
    "sb3_tdmpc_pc2.benchmark moved to sb3_tdmpc_pc2.benchmarks.benchmark; the old path is removed in the next release.",
    FutureWarning,
    stacklevel=2,
)

if __name__ == "__main__":
    cli()
