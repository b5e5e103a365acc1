"""Control steps per second of each H1-hand task under random actions, on one CPU core.

Each control step is ``frame_skip`` = 10 physics steps; episodes that terminate are reset (the reset is
counted in the time). Prints the median over ``--repeats`` timed runs per task::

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


def steps_per_second(env_id: str, steps: int, seed: int = 0) -> float:
    """Control steps per second of ``env_id`` over ``steps`` random-action steps (wall clock)."""
    env = gym.make(env_id)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, size=(steps, *env.action_space.shape)).astype(np.float32)
    env.reset(seed=seed)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="*", default=list(TASK_NAMES))
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--core", type=int, default=0, help="CPU core to pin to (-1: no pinning)")
    args = parser.parse_args()
    if args.core >= 0 and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {args.core})
    print(f"| task | control steps/s (median of {args.repeats} x {args.steps} steps) |")
    print("|---|---|")
    medians = []
    for task in args.tasks:
        runs = [steps_per_second(f"h1hand-{task}", args.steps, seed) for seed in range(args.repeats)]
        medians.append(float(np.median(runs)))
        print(f"| h1hand-{task} | {medians[-1]:.0f} (min {min(runs):.0f}, max {max(runs):.0f}) |", flush=True)
    print(f"| all tasks (median) | {np.median(medians):.0f} |")


if __name__ == "__main__":
    main()
