"""Control steps per second of each H1-hand task under random actions, on one CPU core.

Each control step is ``frame_skip`` = 10 physics steps; episodes that terminate are reset (the reset is
counted in the time). Two rates per task, each the median over ``--repeats`` timed runs: per second of
this process's CPU time (what one core delivers, robust to other load on a shared machine) and per
second of wall-clock time (lower when other processes share the core)::

    python -m envs.h1hand.benchmark --steps 2000 --repeats 5
"""

from __future__ import annotations

import argparse
import os
import time

import gymnasium as gym
import numpy as np

import envs  # noqa: F401  (registers the IDs)
from envs.h1hand import TASK_NAMES


def steps_per_second(env_id: str, steps: int, seed: int = 0) -> tuple[float, float]:
    """Control steps per CPU second and per wall-clock second of ``env_id`` under random actions."""
    env = gym.make(env_id)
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="*", default=list(TASK_NAMES))
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--core", type=int, default=0, help="CPU core to pin to (-1: no pinning)")
    args = parser.parse_args()
    if args.core >= 0 and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {args.core})
    print(f"| task | steps/s per CPU second | steps/s wall clock | (median of {args.repeats} x {args.steps} steps)")
    print("|---|---|---|")
    cpu_medians, wall_medians = [], []
    for task in args.tasks:
        runs = np.array([steps_per_second(f"h1hand-{task}", args.steps, seed) for seed in range(args.repeats)])
        cpu, wall = np.median(runs, axis=0)
        cpu_medians.append(cpu)
        wall_medians.append(wall)
        print(f"| h1hand-{task} | {cpu:.0f} | {wall:.0f} (min {runs[:, 1].min():.0f}) |", flush=True)
    print(f"| median over tasks | {np.median(cpu_medians):.0f} | {np.median(wall_medians):.0f} |")
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    print(f"load average at the end: {load}")

if __name__ == "__main__":
    main()
