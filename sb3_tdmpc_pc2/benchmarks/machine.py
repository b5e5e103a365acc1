"""The process and machine the figures come from: torch threads, peak resident memory, a description.

:func:`torch_threads` runs a block at a given torch thread count (the cpu_small rows run at one),
:func:`peak_rss_mb` reads the peak resident set size of the process, :func:`machine_description` names the
device for the report: the GPU, or the CPU model and its cores, and :func:`provenance` gives the fields every
benchmark JSON records (the commit, the CPU model and cores, torch's version and the command).
"""

from __future__ import annotations

import contextlib
import os
import platform
import resource
import shlex
import subprocess
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import torch as th


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block with ``n`` torch threads, then restore the count."""
    before = th.get_num_threads()
    th.set_num_threads(n)
    try:
        yield
    finally:
        th.set_num_threads(before)


def peak_rss_mb() -> float:
    """Peak resident set size of this process (``ru_maxrss`` is KiB on Linux, bytes on macOS)."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 2**20 if sys.platform == "darwin" else rss / 2**10


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), or what :mod:`platform` knows where that is not readable."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            model = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return model


def machine_description(device: th.device) -> str:
    if device.type == "cuda":
        return th.cuda.get_device_name(device)
    return f"{cpu_model()}, {os.cpu_count()} cores"


#: the checkout holding this package (``sb3_tdmpc_pc2/benchmarks/machine.py`` is three levels below it)
CHECKOUT = Path(__file__).resolve().parents[2]


def git_commit(root: Path = CHECKOUT) -> tuple[str | None, bool | None]:
    """The commit this package runs from and whether tracked files differ from it (``None, None`` where the package
    is not a git checkout's own, e.g. installed from a wheel, or git is missing: no commit is guessed)."""

    def git(*args: str) -> str:
        done = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=30, check=True)
        return done.stdout.strip()

    try:
        if Path(git("rev-parse", "--show-toplevel")).resolve() != root.resolve():
            return None, None  # a repository above an installed package is not this code's
        return git("rev-parse", "HEAD"), bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return None, None


def command_line(module: str, argv: Sequence[str] | None) -> str:
    """The command as it can be pasted back into a shell: ``python -m MODULE ARGS`` (``sys.argv`` when ``argv`` is
    ``None``)."""
    return f"python -m {module} {shlex.join(sys.argv[1:] if argv is None else argv)}".strip()


def provenance(command: str) -> dict[str, Any]:
    """What every benchmark JSON records besides its figures: ``commit`` (and ``dirty``: tracked files changed
    since it), ``machine`` (the CPU model and its cores), ``cpu_model``, ``cpu_cores``, ``torch`` (the version),
    ``python`` and ``command``."""
    commit, dirty = git_commit()
    return {
        "commit": commit,
        "dirty": dirty,
        "machine": f"{cpu_model()}, {os.cpu_count()} cores",
        "cpu_model": cpu_model(),
        "cpu_cores": os.cpu_count(),
        "torch": th.__version__,
        "python": platform.python_version(),
        "command": command,
    }


#: the keys of :func:`provenance`, which every benchmark JSON carries
PROVENANCE_KEYS = ("commit", "dirty", "machine", "cpu_model", "cpu_cores", "torch", "python", "command")
