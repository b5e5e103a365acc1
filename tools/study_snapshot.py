"""The combined ``evaluations.csv`` of ``compare`` grids that are still running (issue 45).

``python -m tools.study_snapshot ~/h1run_long/runs_tdmpcpc2 ~/h1run_long/runs_tdmpc2 --out
results/h1hand-run/long/evaluations.csv`` reads every run of each ``compare --out`` folder (``runs/ALGO/seed_S/``)
and writes the table ``compare`` writes when a grid ends: a row per algo, seed and evaluation, with
``run_seconds`` and ``protocol``. A run that is still going has its evaluations so far (those all its algo's seeds
share) and the wall time of its attempts up to its last checkpoint (``run.json``); the time since is not counted.
It only reads the folders, so it can run beside the grid; ``compare``'s own command would start the runs again.
It prints each run's steps reached and wall time.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path


def snapshot(outs: Sequence[Path], path: Path) -> list[str]:
    """Write the runs of ``outs`` as one ``evaluations.csv`` at ``path``; return a line per run."""
    from sb3_tdmpc_pc2.experiments.evaluations import load_runs, write_evaluations

    results, lines = {}, []
    for out in outs:
        for algo_dir in sorted((out / "runs").iterdir()):
            seeds = sorted(int(d.name.removeprefix("seed_")) for d in algo_dir.glob("seed_*"))
            if seeds != list(range(len(seeds))):
                raise ValueError(f"{algo_dir}: seeds {seeds}, expected 0 .. {len(seeds) - 1}")
            if algo_dir.name in results:
                raise ValueError(f"{algo_dir.name} is in more than one of {[str(o) for o in outs]}")
            results[algo_dir.name] = data = load_runs(out, [algo_dir.name], seeds)[algo_dir.name]
            for seed in seeds:
                info = json.loads((algo_dir / f"seed_{seed}" / "run.json").read_text())
                lines.append(
                    f"{algo_dir.name} seed {seed}: evaluated to {int(data['timesteps'][-1])}, checkpoint at "
                    f"{info['steps']} of {info['timesteps_requested']} steps, {len(info['attempts'])} attempt(s), "
                    f"{data['seconds'][seed] / 3600:.2f} h to that checkpoint, done: {info['done']}"
                )
    path.parent.mkdir(parents=True, exist_ok=True)
    write_evaluations(path, results)
    return lines


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("outs", nargs="+", type=Path, help="compare --out folders")
    parser.add_argument("--out", type=Path, required=True, help="the evaluations.csv to write")
    args = parser.parse_args(argv)
    for line in snapshot(args.outs, args.out):
        print(line)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
