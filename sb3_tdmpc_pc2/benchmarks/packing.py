"""Packed seeds against unpacked runs: env steps per second per core, with evaluations, and where the time goes.

``python -m sb3_tdmpc_pc2.benchmarks.packing --envs h1hand-run cartpole-swingup --packs 1 2 4 8``

Each measurement runs in a fresh process at one torch thread (one core): ``P`` models of ``zoo_configs/cpu_small``'s
sizes (the ``cpu-demo`` preset, compiled) learn together as one pack (:mod:`sb3_tdmpc_pc2.lockstep`), or one model
learns alone (``unpacked``: today's path, what each of ``P`` processes on ``P`` cores would do). After a short seed
phase and burst, and ``--warmup`` planned steps (the compiles fall there, an evaluation's too), ``--steps`` steps
per seed are timed,
ending with one evaluation (a planner and a pi episode under the paper's protocol, with the value bias: the share of
``compare``'s 5 + 5 episodes every 25k steps). Reported per measurement: env steps/s per core (all the pack's seeds
together), the seconds of the first planned step (the compile, on a fresh Inductor cache unless ``--warm-cache``),
and the plan's and the update's milliseconds per seed and step in the window (a pack's rounds divided by P; the
evaluation's plans count as the plan's), and the window's tail after its chunks (the closing evaluation).
``--table FILE.json ...`` prints the table of saved measurements. ``--out`` writes the rows as JSON, each with the
commit, the machine (CPU model and cores), torch's version and the command
(:func:`sb3_tdmpc_pc2.benchmarks.machine.provenance`).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from typing import Any

#: Seed-phase steps and burst updates before the timed window (shorter than compare's runs: only speed is measured).
LEARNING_STARTS = 500
PRETRAIN_STEPS = 20
#: The timed window is split into this many chunks (without the evaluation): their median rate is reported beside
#: the window's rate with the evaluation.
CHUNKS = 5


def measure(env_id: str, mode: str, size: int, steps: int, warmup: int) -> dict[str, Any]:
    """One measurement in this process (see the module docstring): ``mode`` is ``"packed"`` or ``"unpacked"``."""
    import torch as th
    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_tdmpc_pc2 import TDMPCPC2
    from sb3_tdmpc_pc2.callbacks import ValueBiasCallback
    from sb3_tdmpc_pc2.lockstep import Lockstep

    th.set_num_threads(1)
    total = LEARNING_STARTS + warmup + steps
    marks: list[dict[int, float]] = [{} for _ in range(size)]
    timers = {"plan": 0.0, "update": 0.0}

    class Marks(BaseCallback):
        def __init__(self, seed: int) -> None:
            super().__init__()
            self.seed = seed
            self.value_bias: ValueBiasCallback | None = None

        def _init_callback(self) -> None:
            self.value_bias = ValueBiasCallback(env_id, n_eval_episodes=1, n_planner_episodes=1, seed=self.seed)
            self.value_bias.init_callback(self.model)

        def _on_step(self) -> bool:
            step = self.num_timesteps
            if step in (LEARNING_STARTS, LEARNING_STARTS + 1, LEARNING_STARTS + warmup):
                marks[self.seed][step] = time.perf_counter()
            if step == LEARNING_STARTS + warmup and self.seed == 0:  # the plan and update times of the window only
                timers.update(plan=0.0, update=0.0)
            if step == LEARNING_STARTS + warmup // 2:  # untimed: a packed seed's evaluation compiles its own plan
                assert self.value_bias is not None
                self.value_bias.evaluate()
            offset = step - LEARNING_STARTS - warmup
            if offset > 0 and offset % (steps // CHUNKS) == 0:
                marks[self.seed][step] = time.perf_counter()  # chunk ends, before the evaluation
            if step == total:
                assert self.value_bias is not None
                self.value_bias.evaluate()
                marks[self.seed][-1] = time.perf_counter()
            return True

    def make(seed: int) -> TDMPCPC2:
        return TDMPCPC2(
            "TDMPCPolicy",
            env_id,
            preset="cpu-demo",
            seed=seed,
            learning_starts=LEARNING_STARTS,
            pretrain_steps=PRETRAIN_STEPS,
            policy_kwargs=dict(compile=True),
        )

    if mode == "unpacked":
        model = make(0)
        _time_calls(model, timers)
        model.learn(total, callback=Marks(0))
    else:
        lockstep = Lockstep(size)

        def job(seed: int) -> Any:
            def learn() -> Any:
                model = make(seed)
                lockstep.join(seed, model)
                return model.learn(total, callback=Marks(seed))

            return learn

        _time_rounds(lockstep, timers)
        lockstep.run([job(seed) for seed in range(size)])
    start = min(mark[LEARNING_STARTS + warmup] for mark in marks)
    end = max(mark[-1] for mark in marks)
    bounds = [LEARNING_STARTS + warmup + k * (steps // CHUNKS) for k in range(CHUNKS + 1)]
    chunk_rates = [
        (bounds[k + 1] - bounds[k])
        * size
        / (max(mark[bounds[k + 1]] for mark in marks) - max(mark[bounds[k]] for mark in marks))
        for k in range(CHUNKS)
    ]
    first = max(mark[LEARNING_STARTS + 1] - mark[LEARNING_STARTS] for mark in marks)
    planned = steps * size
    return {
        "env": env_id,
        "mode": mode,
        "P": size,
        "steps_per_seed": steps,
        "env_steps_per_s_per_core": steps * size / (end - start),
        "training_chunks_env_steps_per_s": chunk_rates,
        "training_median_env_steps_per_s": float(sorted(chunk_rates)[len(chunk_rates) // 2]),
        "first_planned_step_s": first,
        "plan_ms_per_seed_step": 1000 * timers["plan"] / planned,
        "update_ms_per_seed_step": 1000 * timers["update"] / planned,
    }


def _time_calls(model: Any, timers: dict[str, float]) -> None:
    """Accumulate the wall time of a model's rollout plans (``policy.act``) and updates (``_update``)."""
    for owner, name, key in ((model.policy, "act", "plan"), (model, "_update", "update")):
        original = getattr(owner, name)

        def timed(*args: Any, _original: Any = original, _key: str = key, **kwargs: Any) -> Any:
            began = time.perf_counter()
            try:
                return _original(*args, **kwargs)
            finally:
                timers[_key] += time.perf_counter() - began

        setattr(owner, name, timed)


def _time_rounds(lockstep: Any, timers: dict[str, float]) -> None:
    """Accumulate the wall time of a pack's packed plans and updates (the rounds it executes)."""
    original = lockstep._execute

    def timed(kind: str, payloads: list[Any]) -> Any:
        began = time.perf_counter()
        try:
            return original(kind, payloads)
        finally:
            timers[kind] += time.perf_counter() - began

    lockstep._execute = timed


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_tdmpc_pc2.benchmarks.packing",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--envs", nargs="+", default=["h1hand-run", "cartpole-swingup"])
    parser.add_argument("--packs", nargs="+", type=int, default=[1, 2, 4, 8], help="seeds per pack, P")
    parser.add_argument("--steps", type=int, default=1000, help="timed env steps per seed (a multiple of 5)")
    parser.add_argument("--warmup", type=int, default=100, help="planned steps per seed before the timed window")
    parser.add_argument("--repeats", type=int, default=1, help="measurements of each (env, P); the median is reported")
    parser.add_argument("--warm-cache", action="store_true", help="keep Inductor's cache (default: a fresh one each)")
    parser.add_argument("--out", default=None, help="also write the measurements to this JSON file")
    parser.add_argument(
        "--table", nargs="+", default=None, metavar="JSON", help="print the table of saved measurements (no timing)"
    )
    parser.add_argument("--child", nargs=5, default=None, help=argparse.SUPPRESS)
    return parser.parse_args(argv)


def _child(env_id: str, mode: str, size: int, steps: int, warmup: int, warm_cache: bool) -> dict[str, Any]:
    """:func:`measure` in a fresh process (its own first compile), at one thread."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    with tempfile.TemporaryDirectory() as cache:
        if not warm_cache:
            env["TORCHINDUCTOR_CACHE_DIR"] = cache
        command = [sys.executable, "-m", "sb3_tdmpc_pc2.benchmarks.packing", "--child"]
        command += [env_id, mode, str(size), str(steps), str(warmup)]
        result = subprocess.run(command, env=env, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"measurement {env_id} {mode} P={size} failed:\n{result.stderr[-3000:]}")
    return json.loads(result.stdout.strip().splitlines()[-1])


def tail_seconds(row: dict[str, Any]) -> float:
    """The seconds of a measurement's window outside its chunks: the window (all the pack's seed-steps over the rate
    with the evaluation) less the chunks (each chunk's seed-steps over its rate). That is the closing evaluation,
    and for P > 1 also the spread of the seeds' starts (the window starts at the first seed's, the chunks at the
    last one's)."""
    seed_steps = row["steps_per_seed"] * row["P"]
    chunks = row["training_chunks_env_steps_per_s"]
    return seed_steps / row["env_steps_per_s_per_core"] - sum(seed_steps / len(chunks) / rate for rate in chunks)


def markdown(rows: list[dict[str, Any]]) -> str:
    """The table of BENCHMARKS.md: per env, unpacked first, then each P with its ratio to unpacked."""
    lines = [
        "| env | run | env steps/s per core (with the evaluation) | × unpacked | training alone, median of 5 chunks "
        "| plan ms / seed-step | update ms / seed-step | first planned step (s) | window's tail after the chunks (s) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for env_id in dict.fromkeys(row["env"] for row in rows):
        mine = [row for row in rows if row["env"] == env_id]
        base = next((row for row in mine if row["mode"] == "unpacked"), None)
        for row in mine:
            label = "unpacked" if row["mode"] == "unpacked" else f"packed P = {row['P']}"
            ratio = "-" if base is None else f"{row['env_steps_per_s_per_core'] / base['env_steps_per_s_per_core']:.2f}"
            lines.append(
                f"| {env_id} | {label} | {row['env_steps_per_s_per_core']:.1f} | {ratio} | "
                f"{row['training_median_env_steps_per_s']:.1f} | "
                f"{row['plan_ms_per_seed_step']:.2f} | {row['update_ms_per_seed_step']:.2f} | "
                f"{row['first_planned_step_s']:.0f} | {tail_seconds(row):.1f} |"
            )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    args = parse_args(argv)
    if args.child is not None:
        env_id, mode, size, steps, warmup = args.child
        print(json.dumps(measure(env_id, mode, int(size), int(steps), int(warmup))))
        return []
    if args.table is not None:
        rows = [row for path in args.table for row in json.loads(open(path).read())]
        print(markdown(rows))
        return rows
    import numpy as np

    from sb3_tdmpc_pc2.benchmarks.machine import command_line, provenance

    origin = provenance(command_line("sb3_tdmpc_pc2.benchmarks.packing", argv))  # on every row: the JSON is a list
    rows = []
    for env_id in args.envs:
        runs = [("unpacked", 1)] + [("packed", size) for size in args.packs if size >= 1]
        for mode, size in runs:
            repeats = [
                _child(env_id, mode, size, args.steps, args.warmup, args.warm_cache) for _ in range(args.repeats)
            ]
            row = dict(repeats[0])
            for key in (
                "env_steps_per_s_per_core",
                "first_planned_step_s",
                "plan_ms_per_seed_step",
                "update_ms_per_seed_step",
            ):
                row[key] = float(np.median([r[key] for r in repeats]))
            row["repeats"] = [r["env_steps_per_s_per_core"] for r in repeats]
            row.update(origin)
            rows.append(row)
            print(json.dumps(row), flush=True)
    print(markdown(rows))
    if args.out:
        with open(args.out, "w") as file:
            json.dump(rows, file, indent=1)
    return rows


def cli() -> None:
    main()


if __name__ == "__main__":
    main()
