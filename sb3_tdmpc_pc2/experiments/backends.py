"""Where ``compare``'s runs execute: Ray tasks (a local Ray instance or a cluster) or a local process pool.

Each attempt of a run is a fresh ``python -m sb3_tdmpc_pc2.experiments.compare --worker RUN_DIR`` process; an
attempt that fails (or whose Ray worker is lost) is retried, and the run resumes from its last checkpoint.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from sb3_tdmpc_pc2.experiments.progress import ProgressReporter
from sb3_tdmpc_pc2.experiments.run import NODE_VARIABLE

PACKAGE_ROOT = Path(__file__).resolve().parents[2]
#: The exit code of a run's process, and of ``compare``, stopped by Ctrl-C (128 + SIGINT, as a shell reports it).
INTERRUPTED = 130


def default_threads(num_cpus: int | None, parallel_runs: int, cluster: bool) -> int:
    """Threads per run: the cores shared among the runs that execute at once (1 on a cluster)."""
    if cluster:
        return 1
    cores = num_cpus or os.cpu_count() or 1
    return max(1, cores // max(1, min(parallel_runs, cores)))


def run_grid(
    run_dirs: Sequence[str | Sequence[str]],
    backend: str = "ray",
    address: str | None = None,
    num_cpus: int | None = None,
    max_retries: int = 3,
    threads: int = 1,
) -> None:
    """Run every run folder (each holds its ``spec.json``) to completion, retrying failed attempts.

    :param run_dirs: the run folders; an entry that is a list of folders is a pack (packed seeds), run in one
        process (:func:`~sb3_tdmpc_pc2.experiments.run.run_pack`) and retried as one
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
    flat = [run_dir for job in run_dirs for run_dir in ([job] if isinstance(job, str) else job)]
    packs = [job for job in run_dirs if not isinstance(job, str)]
    packed = f", {sum(map(len, packs))} of them in {len(packs)} pack{'' if len(packs) == 1 else 's'}" if packs else ""
    print(
        f"compare: {len(flat)} run{'' if len(flat) == 1 else 's'}{packed} on {where}; a line per evaluation "
        "below, each run's training log in runs/NAME/seed_S/stdout.log",
        flush=True,
    )
    logs = {job_log(job): job_label(job) for job in run_dirs}
    with ProgressReporter(flat, logs=logs):
        _run_grid(run_dirs, backend, address, num_cpus, max_retries, threads)


def job_log(job: str | Sequence[str]) -> Path:
    """Where a job's process writes its output: a run's ``stdout.log``, or a pack's ``pack_seed_A-B.log`` beside
    its runs (each packed seed's training log is its own ``stdout.log``)."""
    dirs = [job] if isinstance(job, str) else list(job)
    if len(dirs) == 1:
        return Path(dirs[0]) / "stdout.log"
    seeds = [Path(path).name.removeprefix("seed_") for path in dirs]
    return Path(dirs[0]).parent / f"pack_seed_{'-'.join(seeds)}.log"


def job_label(job: str | Sequence[str]) -> str:
    """A job in the grid's lines: ``tdmpcpc2 seed_0`` (as the run's own lines), ``tdmpcpc2 pack of seed_0, seed_1``."""
    dirs = [Path(job)] if isinstance(job, str) else [Path(path) for path in job]
    if len(dirs) == 1:
        return f"{dirs[0].parent.name} {dirs[0].name}"
    return f"{dirs[0].parent.name} pack of {', '.join(path.name for path in dirs)}"


class Interrupted(RuntimeError):
    """A run's process stopped by Ctrl-C (SIGINT): not retried."""


class _Workers:
    """The local pool's run processes, so that Ctrl-C stops every one of them and starts no other."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._processes: set[subprocess.Popen[bytes]] = set()
        self.stopped = False

    def start(self, args: list[str], **kwargs: Any) -> subprocess.Popen[bytes]:
        with self._lock:
            if self.stopped:
                raise Interrupted("interrupted before it started")
            process = subprocess.Popen(args, **kwargs)
            self._processes.add(process)
            return process

    def finished(self, process: subprocess.Popen[bytes]) -> None:
        with self._lock:
            self._processes.discard(process)

    def stop(self, grace: float = 2.0, timeout: float = 60.0) -> None:
        """Start no more processes, and end the running ones: a Ctrl-C in a terminal has reached them already
        (they record it and exit); those still running after ``grace`` seconds get SIGINT, and after ``timeout``
        more, SIGKILL."""
        with self._lock:
            self.stopped = True
            processes = list(self._processes)
        for signal_number, seconds in ((None, grace), (signal.SIGINT, timeout), (signal.SIGKILL, None)):
            deadline = time.monotonic() + (seconds or 0)
            for process in processes:
                if signal_number is not None and process.poll() is None:
                    process.send_signal(signal_number)
            for process in processes:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    process.wait(timeout=None if seconds is None else max(0.0, deadline - time.monotonic()))
            processes = [process for process in processes if process.poll() is None]
            if not processes:
                return


def _run_grid(
    run_dirs: Sequence[str | Sequence[str]],
    backend: str,
    address: str | None,
    num_cpus: int | None,
    max_retries: int,
    threads: int,
) -> None:
    """The body of :func:`run_grid`, without the progress lines."""
    if backend == "local":
        workers = _Workers()

        def with_retries(run_dir: str | Sequence[str]) -> str:
            for attempt in range(max_retries + 1):
                try:
                    return _execute(run_dir, workers)
                except Interrupted:
                    raise
                except RuntimeError:
                    if attempt == max_retries or workers.stopped:
                        raise
            raise AssertionError("unreachable")

        pool = ThreadPoolExecutor(max_workers=max(1, (num_cpus or os.cpu_count() or 1) // threads))
        try:
            list(pool.map(with_retries, run_dirs))
        except KeyboardInterrupt:  # Ctrl-C: no retry, no new run; every running one ends at its last checkpoint
            workers.stop()
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        except Interrupted as error:  # a run's own process was interrupted (SIGINT sent to it alone)
            workers.stop()
            pool.shutdown(wait=True, cancel_futures=True)
            raise KeyboardInterrupt(str(error)) from error
        pool.shutdown(wait=True)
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


def _execute(job: str | Sequence[str], workers: _Workers | None = None) -> str:
    """One attempt of a run (or of a pack of runs, a list of folders), in a fresh Python process; raises if the
    process does not succeed (:class:`Interrupted` if it was stopped by Ctrl-C). ``workers``: the local pool's,
    which starts it. A run's output goes to its ``stdout.log``; a pack's process writes each seed's training log
    there and its own output to ``pack_seed_A-B.log`` beside the runs."""
    dirs = [job] if isinstance(job, str) else list(job)
    run_dir = dirs[0]
    threads = json.loads((Path(run_dir) / "spec.json").read_text()).get("threads", 1)
    python_path = os.pathsep.join([str(PACKAGE_ROOT), os.environ.get("PYTHONPATH", "")])
    env = {
        **os.environ,
        "OMP_NUM_THREADS": str(threads),
        "PYTHONPATH": python_path,
        "PYTHONUNBUFFERED": "1",
        NODE_VARIABLE: _node_name(),
    }
    command = [sys.executable, "-m", "sb3_tdmpc_pc2.experiments.compare", "--worker", *dirs]
    log_path = job_log(job)
    with open(log_path, "a") as log:
        if workers is None:
            code = subprocess.run(command, stdout=log, stderr=subprocess.STDOUT, env=env).returncode
        else:
            process = workers.start(command, stdout=log, stderr=subprocess.STDOUT, env=env)
            try:
                code = process.wait()
            finally:
                workers.finished(process)
    what = f"run {run_dir}" if len(dirs) == 1 else f"pack {', '.join(dirs)}"
    if code in (INTERRUPTED, -signal.SIGINT):
        raise Interrupted(f"{what} was interrupted (Ctrl-C)")
    if code != 0:
        raise RuntimeError(f"{what} exited with code {code} (see {log_path})")
    return run_dir


def _node_name() -> str:
    """This machine's host name, with the Ray node's ID when called in a Ray task."""
    name = socket.gethostname()
    ray = sys.modules.get("ray")  # imported only where Ray runs this
    if ray is not None and ray.is_initialized():
        name += f" (Ray node {ray.get_runtime_context().get_node_id()})"
    return name
