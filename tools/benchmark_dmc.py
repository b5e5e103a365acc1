"""Benchmark: steps/s of the wrapped DMControl env against raw dm-control stepping.

``python -m tools.benchmark_dmc [--tasks cartpole-swingup dog-run] [--steps 2000] [--repeats 5]``

The raw loop steps ``dm_control.suite``'s task ``action_repeat`` times per action; the wrapped loop
steps ``gym.make(env_id)`` (Gymnasium's wrappers, action rescaling and observation flattening
included). Both start from the same seed and take the same actions, so they simulate the same
trajectory, and they run in lockstep, alternating every ``chunk`` agent steps, so that load from
other processes hits both alike. Resets are not timed. Figures are agent steps per second, the
median over ``repeats`` runs.
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np

import envs  # noqa: F401  (registers the IDs)
from envs.dmc.tasks import resolve


def benchmark(
    env_id: str, steps: int = 2000, repeats: int = 5, chunk: int = 25, action_repeat: int = 2
) -> dict[str, float]:
    """Median raw and wrapped agent steps/s of ``env_id`` and the wrapper's overhead in percent.

    :param env_id: A DMControl ID.
    :param steps: Agent steps per run.
    :param repeats: Runs; the medians are reported.
    :param chunk: Agent steps timed in one go before switching loops.
    :param action_repeat: dm-control steps per agent step, in both loops.
    """
    from dm_control import suite

    seed = 0
    raw = suite.load(*resolve(env_id), task_kwargs={"random": seed})
    wrapped = gym.make(env_id, action_repeat=action_repeat)
    assert isinstance(wrapped.action_space, gym.spaces.Box)  # DMCEnv's Box(-1, 1)
    act_dim = wrapped.action_space.shape[0]
    actions = np.random.default_rng(seed).uniform(-1.0, 1.0, size=(steps, act_dim)).astype(np.float32)
    raw.reset()
    wrapped.reset(seed=seed)
    clock = time.perf_counter
    raw_rates, wrapped_rates = [], []
    for _ in range(repeats):
        raw_time = wrapped_time = 0.0
        for start in range(0, steps, chunk):
            block = actions[start : start + chunk]
            t0 = clock()
            for action in block:
                for _ in range(action_repeat):
                    timestep = raw.step(action)
            t1 = clock()
            for action in block:
                _, _, terminated, truncated, _ = wrapped.step(action)
            t2 = clock()
            raw_time += t1 - t0
            wrapped_time += t2 - t1
            if timestep.last() or terminated or truncated:  # both end after 500 agent steps
                raw.reset()
                wrapped.reset()
        raw_rates.append(steps / raw_time)
        wrapped_rates.append(steps / wrapped_time)
    raw.close()
    wrapped.close()
    overhead = statistics.median(r / w - 1.0 for r, w in zip(raw_rates, wrapped_rates, strict=True))
    return {
        "raw": statistics.median(raw_rates),
        "wrapped": statistics.median(wrapped_rates),
        "overhead_pct": 100.0 * overhead,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=["cartpole-swingup", "dog-run"])
    parser.add_argument("--steps", type=int, default=2000, help="agent steps per run")
    parser.add_argument("--repeats", type=int, default=5, help="runs per task; medians are reported")
    args = parser.parse_args()
    print("| task | raw dm-control (agent steps/s) | wrapped env (agent steps/s) | overhead |")
    print("|---|---:|---:|---:|")
    for env_id in args.tasks:
        result = benchmark(env_id, args.steps, args.repeats)
        print(f"| `{env_id}` | {result['raw']:.0f} | {result['wrapped']:.0f} | {result['overhead_pct']:+.1f} % |")


if __name__ == "__main__":
    main()
