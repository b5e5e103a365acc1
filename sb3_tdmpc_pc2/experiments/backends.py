"""Where ``compare``'s runs execute: Ray tasks (a local Ray instance or a cluster) or a local process pool.

Each attempt of a run is a fresh ``python -m sb3_tdmpc_pc2.experiments.compare --worker RUN_DIR`` process; an
attempt that fails (or whose Ray worker is lost) is retried, and the run resumes from its last checkpoint.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from sb3_tdmpc_pc2.experiments.progress import ProgressReporter
from sb3_tdmpc_pc2.experiments.run import NODE_VARIABLE

PACKAGE_ROOT = Path(__file__).resolve().parents[2]


def default_threads(num_cpus: int | None, parallel_runs: int, cluster: bool) -> int:
    """Threads per run: the cores shared among the runs that execute at once (1 on a cluster)."""
    if cluster:
        return 1
    cores = num_cpus or os.cpu_count() or 1
    return max(1, cores // max(1, min(parallel_runs, cores)))


def run_grid(
    run_dirs: Sequence[str],
    backend: str = "ray",
    address: str | None = None,
    num_cpus: int | None = None,
    max_retries: int = 3,
    threads: int = 1,
) -> None:
    """Run every run folder (each holds its ``spec.json``) to completion, retrying failed attempts.

    :param run_dirs: the run folders
    :param backend: ``"ray"`` (tasks on a local or existing Ray cluster) or ``"local"`` (a thread pool
        of subprocesses on this machine)
    :param address: the Ray cluster to join; ``None`` starts a local one
    :param num_cpus: cores to use (a local Ray instance or pool); ``None``: all cores
    :param max_retries: attempts after the first of a run whose process or worker dies
    :param threads: threads of each run's process; a Ray task reserves as many CPUs, and the local pool
        runs ``num_cpus // threads`` runs at once
    """
    where = (
        "a local process pool"
        if backend == "local"
        else f"the Ray cluster at {address}"
        if address is not None
        else "a local Ray instance"
    )
    print(
        f"compare: {len(run_dirs)} run{'s' if len(run_dirs) > 1 else ''} on {where}; a line per evaluation "
        "below, each run's training log in runs/NAME/seed_S/stdout.log",
        flush=True,
    )
    with ProgressReporter(run_dirs):
        _run_grid(run_dirs, backend, address, num_cpus, max_retries, threads)


def _run_grid(
    run_dirs: Sequence[str], backend: str, address: str | None, num_cpus: int | None, max_retries: int, threads: int
) -> None:
    """The body of :func:`run_grid`, without the progress lines."""
    if backend == "local":

        def with_retries(run_dir: str) -> str:
            for attempt in range(max_retries + 1):
                try:
                    return _execute(run_dir)
                except RuntimeError:
                    if attempt == max_retries:
                        raise
            raise AssertionError("unreachable")

        with ThreadPoolExecutor(max_workers=max(1, (num_cpus or os.cpu_count() or 1) // threads)) as pool:
            list(pool.map(with_retries, run_dirs))
        return
    import ray

    started = not ray.is_initialized()
    if started:
        kwargs: dict[str, Any] = {"address": address, "log_to_driver": False}
        if address is None:
            kwargs.update(num_cpus=num_cpus, include_dashboard=False)
        try:
            ray.init(**kwargs)
        except ConnectionError as error:  # ray.exceptions.AuthenticationError among them
            raise ValueError(
                f'--address {address}: could not join the Ray cluster: {error} (README.md, "Ray cluster", lists the '
                "steps: the same RAY_AUTH_TOKEN, or ~/.ray/auth_token, on every node and here; "
                "or RAY_AUTH_MODE=disabled everywhere on a trusted machine.)"
            ) from error
    try:
        task = ray.remote(num_cpus=threads, max_retries=max_retries, retry_exceptions=True)(_execute)
        ray.get([task.remote(run_dir) for run_dir in run_dirs])
    finally:
        if started:
            ray.shutdown()


def _execute(run_dir: str) -> str:
    """One attempt of a run, in a fresh Python process; raises if the process does not succeed."""
    threads = json.loads((Path(run_dir) / "spec.json").read_text()).get("threads", 1)
    python_path = os.pathsep.join([str(PACKAGE_ROOT), os.environ.get("PYTHONPATH", "")])
    env = {
        **os.environ,
        "OMP_NUM_THREADS": str(threads),
        "PYTHONPATH": python_path,
        "PYTHONUNBUFFERED": "1",
        NODE_VARIABLE: _node_name(),
    }
    with open(Path(run_dir) / "stdout.log", "a") as log:
        code = subprocess.run(
            [sys.executable, "-m", "sb3_tdmpc_pc2.experiments.compare", "--worker", run_dir],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env,
        ).returncode
    if code != 0:
        raise RuntimeError(f"run {run_dir} exited with code {code} (see its stdout.log)")
    return run_dir


def _node_name() -> str:
    """This machine's host name, with the Ray node's ID when called in a Ray task."""
    name = socket.gethostname()
    ray = sys.modules.get("ray")  # imported only where Ray runs this
    if ray is not None and ray.is_initialized():
        name += f" (Ray node {ray.get_runtime_context().get_node_id()})"
    return name
