"""Control steps per second of each H1-hand task under random actions, on one CPU core.

Each control step is ``frame_skip`` = 10 physics steps; episodes that terminate are reset (the reset is
counted in the time). Two rates per task, each the median over ``--repeats`` timed runs: per second of
this process's CPU time (what one core delivers, robust to other load on a shared machine) and per
second of wall-clock time (lower when other processes share the core)::

    python -m tools.benchmark_h1hand --steps 2000 --repeats 5

With ``--upstream-path DIR`` (a folder holding HumanoidBench's ``humanoid_bench`` package), upstream's
``h1hand-<task>-v0`` is timed the same way in the same run, interleaved with ours, and the table gains its
CPU-time rate and our speed-up. Upstream is never needed otherwise. ``--collision primitive`` times our
environments with the fitted primitive collision shapes instead of upstream's hulls (the default).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import sys
import time
import types
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import envs  # noqa: F401  (registers the IDs)
from envs import h1hand
from envs.h1hand import IMPLEMENTATION, TASK_NAMES, UPSTREAM_PACKAGE


def steps_per_second(env_id: str, steps: int, seed: int = 0, **make_kwargs: Any) -> tuple[float, float]:
    """Control steps per CPU second and per wall-clock second of ``env_id`` under random actions."""
    env = gym.make(env_id, **make_kwargs)
    assert isinstance(env.action_space, gym.spaces.Box)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, size=(steps, *env.action_space.shape)).astype(np.float32)
    env.reset(seed=seed)
    start, start_cpu = time.perf_counter(), time.process_time()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    elapsed, elapsed_cpu = time.perf_counter() - start, time.process_time() - start_cpu
    env.close()
    return steps / elapsed_cpu, steps / elapsed


def import_upstream(path: Path) -> None:
    """Import HumanoidBench from ``path``, which registers its ``h1hand-<task>-v0`` beside our IDs.

    Upstream imports jax and flax only for its hierarchical-policy wrappers; where they are not installed,
    empty stand-in modules let the package import (the flat tasks never use them). Gymnasium refuses a
    versioned ID beside an unversioned one of the same name, so ours leave the registry while upstream
    registers, then come back with their ``-v1`` aliases that keep ours the default for the short names.
    """
    if not (path / UPSTREAM_PACKAGE / "__init__.py").exists():
        raise ValueError(f"No {UPSTREAM_PACKAGE!r} package in {path}.")
    sys.path.insert(0, str(path))
    for package, submodule in (("jax", "jax.numpy"), ("flax", "flax.linen")):
        if package not in sys.modules and importlib.util.find_spec(package) is None:
            sys.modules[package], sys.modules[submodule] = types.ModuleType(package), types.ModuleType(submodule)
    ours = {
        env_id: spec for env_id, spec in gym.registry.items() if spec.kwargs.get("implementation") == IMPLEMENTATION
    }
    for env_id in ours:
        del gym.registry[env_id]
    try:
        importlib.import_module(UPSTREAM_PACKAGE)
    finally:
        gym.registry.update(ours)
    h1hand.register()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="*", default=list(TASK_NAMES))
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--core", type=int, default=0, help="CPU core to pin to (-1: no pinning)")
    parser.add_argument(
        "--collision",
        choices=("hull", "primitive"),
        default="hull",
        help="our robot's collision model (upstream's hulls, or the fitted primitives)",
    )
    parser.add_argument(
        "--upstream-path",
        type=Path,
        default=None,
        help="folder holding HumanoidBench's humanoid_bench package: time upstream too",
    )
    args = parser.parse_args()
    unknown = sorted(set(args.tasks) - set(TASK_NAMES))
    if unknown:
        parser.error(f"unknown tasks {unknown}; choose from {list(TASK_NAMES)}")
    if args.core >= 0 and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {args.core})
    upstream = args.upstream_path is not None
    if upstream:
        import_upstream(args.upstream_path)
    header = "| task | steps/s per CPU second | steps/s wall clock |"
    if upstream:
        header += " upstream steps/s per CPU second | ours / upstream |"
    print(f"{header} (median of {args.repeats} x {args.steps} steps; collision={args.collision})")
    print("|---" * (header.count("|") - 1) + "|")
    cpu_medians, wall_medians, ratios = [], [], []
    for task in args.tasks:
        runs, upstream_runs = [], []
        for seed in range(args.repeats):  # interleaved, so both see the same machine load
            runs.append(steps_per_second(f"h1hand-{task}", args.steps, seed, collision=args.collision))
            if upstream:
                upstream_runs.append(steps_per_second(f"h1hand-{task}-v0", args.steps, seed, render_mode=None)[0])
        runs_array = np.array(runs)
        cpu, wall = np.median(runs_array, axis=0)
        cpu_medians.append(cpu)
        wall_medians.append(wall)
        row = f"| h1hand-{task} | {cpu:.0f} | {wall:.0f} (min {runs_array[:, 1].min():.0f}) |"
        if upstream:
            upstream_cpu = float(np.median(upstream_runs))
            ratios.append(cpu / upstream_cpu)
            row += f" {upstream_cpu:.0f} | {cpu / upstream_cpu:.2f} |"
        print(row, flush=True)
    footer = f"| median over tasks | {np.median(cpu_medians):.0f} | {np.median(wall_medians):.0f} |"
    if upstream:
        footer += f" | {np.median(ratios):.2f} (min {np.min(ratios):.2f}) |"
    print(footer)
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    print(f"load average at the end: {load}")


if __name__ == "__main__":
    main()
