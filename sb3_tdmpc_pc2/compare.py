"""Deprecated alias of :mod:`sb3_tdmpc_pc2.experiments.compare`, kept for one release: the module moved in the
package layout of 0.2.0 (see the CHANGELOG). ``python -m sb3_tdmpc_pc2.compare`` still runs it."""

import warnings

from sb3_tdmpc_pc2.experiments.compare import *  # noqa: F403  (the old import path keeps working)
from sb3_tdmpc_pc2.experiments.compare import cli

warnings.warn(
    "sb3_tdmpc_pc2.compare moved to sb3_tdmpc_pc2.experiments.compare; the old path is removed in the next release.",
    FutureWarning,
    stacklevel=2,
)

if __name__ == "__main__":
    cli()
