"""The training metrics of ``compare``'s runs as one table: what the SB3 logger printed, per dump.

``python -m sb3_tdmpc_pc2.experiments.training_log --runs compare/quadruped-walk --out training.csv`` reads every
``runs/NAME/seed_S/stdout.log`` under ``--runs`` (the SB3 logger's tables, one dump per episode) and writes
``training.csv``: ``algo, seed, timesteps`` and the chosen metrics (default: the running Q scale ``S_q``
(``train/q_scale``), whether the prior was on (``train/prior_active``), π's log-likelihood of its own samples
(``train/pi_log_prob``, the reference's d-scaled convention: it grows as π's standard deviation shrinks) and the
planner's mean std (``rollout/plan_std``)). A dump that lacks a metric leaves its cell empty. Small enough to
publish beside ``evaluations.csv``, and what a curve of S_q or of π's spread rests on: ``--figure FILE`` draws
each of the chosen metrics against the steps, a panel per metric and a line per run.
"""

from __future__ import annotations

import argparse
import csv
import io
import re
from collections.abc import Iterator, Sequence
from pathlib import Path

from sb3_tdmpc_pc2.atomic import write_atomically

DEFAULT_KEYS = ("train/q_scale", "train/prior_active", "train/pi_log_prob", "rollout/plan_std")
_ROW = re.compile(r"^\|\s+(\S+)\s+\|\s+(\S*)\s+\|$")


def dumps(text: str) -> Iterator[dict[str, float]]:
    """The logger's tables in ``text``, each as ``{"section/key": value}`` (numbers only)."""
    table: dict[str, float] = {}
    section = ""
    for line in text.splitlines():
        if line.startswith("---"):
            if table and line.strip("-") == "" and _is_closing(table):
                yield table
                table, section = {}, ""
            continue
        match = _ROW.match(line.rstrip())
        if match is None:
            continue
        name, value = match.groups()
        if name.endswith("/") and value == "":
            section = name
            continue
        try:
            table[section + name] = float(value)
        except ValueError:
            continue


def _is_closing(table: dict[str, float]) -> bool:
    return "time/total_timesteps" in table


def run_rows(stdout_log: Path, keys: Sequence[str]) -> list[dict[str, object]]:
    """A row per dump of one run's ``stdout.log``: ``algo`` and ``seed`` from its folder (``NAME/seed_S``)."""
    algo, seed = stdout_log.parent.parent.name, int(stdout_log.parent.name.removeprefix("seed_"))
    rows = []
    for table in dumps(stdout_log.read_text()):
        if not any(key in table for key in keys):  # an evaluation's dump, or the random phase's
            continue
        row: dict[str, object] = {"algo": algo, "seed": seed, "timesteps": int(table["time/total_timesteps"])}
        row.update({key: table.get(key, "") for key in keys})
        rows.append(row)
    return rows


def collect(runs: Sequence[Path], keys: Sequence[str] = DEFAULT_KEYS) -> list[dict[str, object]]:
    """The rows of every ``runs/NAME/seed_S/stdout.log`` below the given ``compare`` folders (or run folders).

    :raises ValueError: where no ``stdout.log`` is found
    """
    logs = sorted(
        {
            log
            for root in runs
            for log in ([root / "stdout.log"] if (root / "stdout.log").is_file() else root.glob("**/seed_*/stdout.log"))
        }
    )
    if not logs:
        raise ValueError(f"no runs/NAME/seed_S/stdout.log under {', '.join(map(str, runs))}.")
    return [row for log in logs for row in run_rows(log, keys)]


def write(rows: list[dict[str, object]], keys: Sequence[str], out: Path) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, ["algo", "seed", "timesteps", *keys], lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_atomically(out, lambda file: file.write(buffer.getvalue().encode()))


def plot(rows: list[dict[str, object]], keys: Sequence[str], path: Path) -> None:
    """A panel per metric, a line per (algo, seed), against the environment steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = sorted({(str(row["algo"]), int(str(row["seed"]))) for row in rows})
    algos = sorted({algo for algo, _ in runs})
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.6), squeeze=False)
    for ax, key in zip(axes[0], keys, strict=True):
        for algo, seed in runs:
            points = [
                (row["timesteps"], row[key])
                for row in rows
                if (row["algo"], row["seed"]) == (algo, seed) and row[key] != ""
            ]
            if points:
                steps, values = zip(*points, strict=True)
                ax.plot(
                    steps, values, color=f"C{algos.index(algo)}", alpha=0.8, linewidth=1, label=f"{algo} seed {seed}"
                )
        ax.set_title(key)
        ax.set_xlabel("environment steps")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    write_atomically(path, lambda file: fig.savefig(file, format="png", dpi=110))
    plt.close(fig)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_tdmpc_pc2.experiments.training_log",
        description="The training metrics that compare's runs logged (stdout.log), as one CSV table.",
    )
    parser.add_argument("--runs", type=Path, nargs="+", required=True, help="compare --out folders, or run folders")
    parser.add_argument("--keys", nargs="+", default=list(DEFAULT_KEYS), help="logger keys (section/name)")
    parser.add_argument("--out", type=Path, required=True, help="the CSV file to write")
    parser.add_argument("--figure", type=Path, help="also draw the metrics against the steps into this PNG")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(argv)
    rows = collect(args.runs, args.keys)
    write(rows, args.keys, args.out)
    if args.figure is not None:
        plot(rows, args.keys, args.figure)
    print(f"wrote {len(rows)} rows to {args.out}")


if __name__ == "__main__":
    main()
