"""The two evaluation protocols side by side: the same saved models, from the same initial states.

``python -m sb3_tdmpc_pc2.experiments.protocols --runs RUN_DIR [RUN_DIR ...] --episodes 30 --out DIR``

(``--tables EPISODES.csv ...`` adds the episodes of earlier calls to the table, or with no ``--runs`` only
tabulates them.)

Each run folder of ``compare`` (its ``spec.json`` names the env and algorithm, ``final_model.zip`` is the model; a
model file can be given as ``MODEL.zip@ENV`` instead) is evaluated for ``--episodes`` planner episodes under each
protocol of :mod:`sb3_tdmpc_pc2.evaluation`: ``paper`` (fresh MPPI noise at each decision) and ``fixed``
(``predict(deterministic=True)``). Episode ``i`` of both starts from the same initial state (the env reset with
seed ``--seed + i``), so the differences are paired. Written to ``--out``:

* ``episodes.csv``: ``model, env, algo, steps, episode, protocol, return``;
* ``results.md``: per model the mean return under each protocol and the mean paired difference (paper − fixed)
  with a 95 % bootstrap CI over episodes, and the mean over models of the per-model differences (absolute and
  relative to the fixed protocol's mean) with a 95 % bootstrap CI over models.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_tdmpc_pc2.atomic import write_atomically
from sb3_tdmpc_pc2.experiments.evaluations import program_name


def _model_specs(items: Sequence[str]) -> list[dict[str, str]]:
    """``{"label", "path", "env", "algo"}`` of each ``--runs`` item (a run folder, or ``MODEL.zip@ENV``)."""
    specs = []
    for item in items:
        if "@" in item:
            path, env = item.rsplit("@", 1)
            specs.append({"label": Path(path).stem, "path": path, "env": env, "algo": ""})
            continue
        run_dir = Path(item)
        spec = json.loads((run_dir / "spec.json").read_text())
        label = f"{spec['env']}/{spec['name']}/seed_{spec['seed']}"
        specs.append(
            {"label": label, "path": str(run_dir / "final_model.zip"), "env": spec["env"], "algo": spec["algo"]}
        )
    return specs


def episode_return(model: Any, env: Any, seed: int) -> float:
    """One planner episode of ``model`` (``predict(deterministic=True)``, warm start threaded) from ``reset(seed)``."""
    obs, _ = env.reset(seed=seed)
    state, start, total, done = None, True, 0.0, False
    while not done:
        action, state = model.predict(obs, state=state, episode_start=np.array([start]), deterministic=True)
        obs, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        start, done = False, terminated or truncated
    return total


def evaluate(specs: Sequence[dict[str, str]], episodes: int, seed: int) -> list[dict[str, Any]]:
    """Every episode of every model under both protocols (the paper's first, then the fixed one)."""
    import gymnasium as gym
    import torch as th

    from sb3_tdmpc_pc2 import TDMPCPC2
    from sb3_tdmpc_pc2.evaluation import protocol

    rows = []
    for spec in specs:
        env = gym.make(spec["env"])
        model = TDMPCPC2.load(spec["path"], env=spec["env"], device="cpu")
        th.manual_seed(seed)  # the paper protocol's fresh draws, repeatable from run to run
        for name in ("paper", "fixed"):
            with protocol(model, name):
                for episode in range(episodes):
                    value = episode_return(model, env, seed + episode)
                    rows.append(
                        {
                            "model": spec["label"],
                            "env": spec["env"],
                            "algo": spec["algo"] or getattr(model, "policy_objective", type(model).__name__.lower()),
                            "steps": model.num_timesteps,
                            "episode": episode,
                            "protocol": name,
                            "return": value,
                        }
                    )
        env.close()
        print(f"protocols: {spec['label']} done", flush=True)
    return rows


def _bootstrap_mean_ci(values: np.ndarray, reps: int, rng: np.random.Generator) -> tuple[float, float]:
    means = rng.choice(values, size=(reps, len(values)), replace=True).mean(axis=1)
    return float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def markdown(table: Any, reps: int = 2000, seed: int = 0) -> str:
    """The results page (see the module docstring) from the episodes' table."""
    rng = np.random.default_rng(seed)
    lines = [
        "| model | env | algo | steps | episodes | paper (fresh noise) | fixed noise | paper − fixed [95 % CI] "
        "| relative |",
        "|---|---|---|---:|---:|---:|---:|---|---:|",
    ]
    differences, relatives = [], []
    for label, rows in table.groupby("model", sort=False):
        paper = rows[rows["protocol"] == "paper"].sort_values("episode")["return"].to_numpy()
        fixed = rows[rows["protocol"] == "fixed"].sort_values("episode")["return"].to_numpy()
        paired = paper - fixed
        low, high = _bootstrap_mean_ci(paired, reps, rng)
        relative = paired.mean() / max(abs(fixed.mean()), 1e-8)
        differences.append(paired.mean())
        relatives.append(relative)
        first = rows.iloc[0]
        lines.append(
            f"| {label} | {first['env']} | {first['algo']} | {first['steps']} | {len(paired)} | {paper.mean():.1f} | "
            f"{fixed.mean():.1f} | {paired.mean():+.1f} [{low:+.1f}, {high:+.1f}] | {100 * relative:+.1f} % |"
        )
    differences_array, relatives_array = np.array(differences), np.array(relatives)
    low, high = _bootstrap_mean_ci(differences_array, reps, rng)
    rel_low, rel_high = _bootstrap_mean_ci(relatives_array, reps, rng)
    lines += [
        "",
        f"Mean over the {len(differences)} models of the per-model paired difference: "
        f"{differences_array.mean():+.1f} [{low:+.1f}, {high:+.1f}] return, "
        f"{100 * relatives_array.mean():+.1f} % [{100 * rel_low:+.1f}, {100 * rel_high:+.1f}] of the fixed protocol's "
        f"mean (95 % bootstrap CIs over models, {reps} replicates); per model the differences range from "
        f"{100 * relatives_array.min():+.1f} % to {100 * relatives_array.max():+.1f} %, and "
        f"{int((differences_array > 0).sum())} of {len(differences)} are positive.",
    ]
    return "\n".join(lines) + "\n"


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog=program_name("sb3_tdmpc_pc2.experiments.protocols"),
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--runs", nargs="+", default=[], help="compare run folders, or MODEL.zip@ENV")
    parser.add_argument(
        "--tables",
        nargs="+",
        default=[],
        type=Path,
        help="episodes.csv files of earlier calls, tabulated with the runs",
    )
    parser.add_argument("--episodes", type=int, default=30, help="planner episodes per model and protocol")
    parser.add_argument("--seed", type=int, default=1000, help="episode i starts from the env reset with seed + i")
    parser.add_argument("--out", type=Path, required=True, help="folder for episodes.csv and results.md")
    parser.add_argument("--bootstrap-reps", type=int, default=2000)
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> str:
    import pandas as pd

    from sb3_tdmpc_pc2.presets import choose_threads

    args = parse_args(argv)
    if not args.runs and not args.tables:
        raise SystemExit("protocols: give --runs to evaluate, --tables to tabulate, or both.")
    choose_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    frames = [pd.read_csv(path) for path in args.tables]
    if args.runs:
        frames.append(pd.DataFrame(evaluate(_model_specs(args.runs), args.episodes, args.seed)))
    table = pd.concat(frames, ignore_index=True)
    text = table.to_csv(index=False, float_format="%.6g")
    write_atomically(args.out / "episodes.csv", lambda file: file.write(text.encode()))
    page = markdown(table, args.bootstrap_reps)
    write_atomically(args.out / "results.md", lambda file: file.write(page.encode()))
    print(page)
    return page


def cli() -> None:
    main()


if __name__ == "__main__":
    main()
