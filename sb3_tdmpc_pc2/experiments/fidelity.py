"""Whether two training loops' runs of one algorithm come from the same distribution: ours against the reference's.

``python -m sb3_tdmpc_pc2.experiments.fidelity --env quadruped-walk --evaluations RUN/evaluations.csv ...
--out results/quadruped-walk/reference_loop --steps 25000 50000`` reads ``compare``'s and
:mod:`~sb3_tdmpc_pc2.experiments.reference_loop`'s ``evaluations.csv`` files (any number; rows are told apart by
their ``algo``, ``protocol`` and ``seed`` columns), pairs each of our algorithms with the reference's run of it
(``tdmpcpc2`` with ``reference_tdmpcpc2``, ``tdmpc2`` with ``reference_tdmpc2``; a variant arm ``ALGO_NAME``, such as
``tdmpc2_qdrop_always``, with the reference's ``ALGO``, after the two), and writes into ``--out``:

* ``evaluations.csv``: every row of every input, one table (what the results rest on); where our arms are there
  under both evaluation protocols, ``--protocol`` says which of them the figure and the page compare;
* ``learning_curves.png``: a panel per algorithm, our loop's and the reference's mean return over seeds with
  the seeds' range, and each seed thin;
* ``results.md``: at each ``--steps``, per arm, the seeds that reached it, their returns, the mean and the IQM
  with 95 % stratified-bootstrap CIs (rliable, seeded), π's return and the value bias; and per algorithm the
  verdict of the issue's test: the two loops agree at a step when the 95 % CIs of their mean returns overlap,
  or our mean lies inside the reference's seed range; with fewer than 3 seeds in either arm the verdict is
  marked provisional; then, with ``--notes FILE``, that file's text (how the runs were made: commands,
  configuration, wall times), so a republished page keeps it.

A run that has not reached a step is left out there (the table says how many seeds each row holds).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_tdmpc_pc2.atomic import write_atomically
from sb3_tdmpc_pc2.experiments.evaluations import program_name, read_table
from sb3_tdmpc_pc2.experiments.statistics import interval_estimates

#: our algorithm -> the reference's label of the same algorithm (:data:`reference_loop.ALGO_LABELS`)
PAIRS = {"tdmpcpc2": "reference_tdmpcpc2", "tdmpc2": "reference_tdmpc2"}
TITLES = {"tdmpcpc2": "TD-M(PC)²", "tdmpc2": "TD-MPC2"}
#: seeds per arm below which a verdict is marked provisional (the issue asks for 3 of each)
MIN_SEEDS = 3


def arm_pairs(table: Any) -> list[tuple[str, str, str]]:
    """(our arm, the reference's arm, title) per comparison: both algorithms, then each variant arm of ``table``
    (``ALGO_NAME``, paired with the reference's ``ALGO``) in name order."""
    pairs = [(ours, reference, TITLES[ours]) for ours, reference in PAIRS.items()]
    arms = {str(algo) for algo in table["algo"]} - set(PAIRS) - set(PAIRS.values())
    for arm in sorted(arms):
        bases = [algo for algo in PAIRS if arm.startswith(f"{algo}_")]
        if bases and not arm.startswith("reference_"):
            base = max(bases, key=len)
            pairs.append((arm, PAIRS[base], f"{TITLES[base]} ({arm.removeprefix(base + '_')})"))
    return pairs


def load_tables(paths: Sequence[Path]) -> Any:
    """Every row of the ``evaluations.csv`` files, one table, a row per (algo, protocol, seed, timesteps): our arms
    may be there under both evaluation protocols (:func:`our_protocol` chooses one).

    :raises ValueError: for a file without the columns of ``compare``'s table, or a row given twice
    :raises DamagedTableError: for a file that cannot be read as written (a row cut off, a value not a number, ...)
    """
    import pandas as pd

    frames = []
    for path in paths:
        if not path.is_file():
            raise ValueError(f"--evaluations {path}: no such file.")
        frame = read_table(path, ("algo", "seed", "timesteps", "mean_reward"))
        if "protocol" not in frame:  # made before the column: the reference evaluates with fresh noise, we did not
            frame["protocol"] = ["paper" if str(algo).startswith("reference_") else "fixed" for algo in frame["algo"]]
        frames.append(frame)
    table = pd.concat(frames, ignore_index=True)
    table["protocol"] = table["protocol"].astype(str)
    twice = table.duplicated(["algo", "protocol", "seed", "timesteps"])
    if twice.any():
        first = table[twice].iloc[0]
        raise ValueError(
            f"{first['algo']} seed {first['seed']} step {first['timesteps']} ({first['protocol']} protocol) is in "
            "more than one input; give each run's evaluations once."
        )
    return table.sort_values(["algo", "protocol", "seed", "timesteps"]).reset_index(drop=True)


def our_protocol(table: Any, protocol: str | None) -> Any:
    """The rows to compare: the reference's arms, and ours evaluated under ``protocol`` (all of ours when ``None``).

    An arm of ours with no rows of ``protocol`` is left out (a variant run under the other protocol only).

    :raises ValueError: when one of our arms has rows of both protocols and ``protocol`` is not given, or none of our
        arms has rows of ``protocol``
    """
    ours = ~table["algo"].astype(str).str.startswith("reference_")
    if protocol is not None:
        kept = table[~ours | (table["protocol"] == protocol)]
        absent = sorted(
            set(table[ours]["algo"]) - set(kept[~kept["algo"].astype(str).str.startswith("reference_")]["algo"])
        )
        if absent and len(absent) == len(set(table[ours]["algo"])):
            raise ValueError(f"no evaluations of {', '.join(absent)} under protocol {protocol}.")
        return kept.reset_index(drop=True)
    for algo, rows in table[ours].groupby("algo"):
        protocols = sorted(set(rows["protocol"]))
        if len(protocols) > 1:
            raise ValueError(
                f"{algo} has evaluations under more than one protocol ({', '.join(protocols)}): choose the ones "
                f"to compare with {' or '.join(f'--protocol {name}' for name in protocols)}."
            )
    return table


def at_step(table: Any, algo: str, step: int) -> Any:
    """The rows of ``algo`` at ``step``, a row per seed that reached it."""
    return table[(table["algo"] == algo) & (table["timesteps"] == step)].sort_values("seed")


def over_the_run(table: Any, algo: str, step: int) -> Any:
    """A row per seed of ``algo`` that reached ``step``: the means of its evaluations up to ``step`` (the
    planner's return, π's, the value bias), a less noisy figure than one evaluation of 5 episodes."""
    rows = table[(table["algo"] == algo) & (table["timesteps"] <= step)]
    reached = table[(table["algo"] == algo) & (table["timesteps"] == step)]["seed"]
    rows = rows[rows["seed"].isin(reached)]
    columns = [c for c in ("mean_reward", "mean_reward_pi", "value_bias_pct") if c in rows]
    return rows.groupby("seed", as_index=False)[columns].mean().sort_values("seed")


def arm_summary(rows: Any, reps: int, seed: int = 0, column: str = "mean_reward") -> dict[str, Any]:
    """Seeds, returns, mean and IQM with their 95 % CIs, π's return and the value bias, of one arm at a step
    (``column``: the return the statistics are of, the planner's or π's)."""
    if column not in rows or rows[column].isna().any():
        return {"seeds": rows["seed"].tolist(), "returns": np.array([])}
    returns = rows[column].to_numpy(dtype=float)
    summary: dict[str, Any] = {"seeds": rows["seed"].tolist(), "returns": returns}
    if len(returns) == 0:
        return summary
    estimates = interval_estimates(returns[:, None], reps, seed=seed)
    for stat in ("mean", "iqm"):
        point, ci = estimates[stat]
        summary[stat] = (float(point[0]), float(ci[0][0]), float(ci[1][0]))
    for column in ("mean_reward_pi", "value_bias_pct"):
        if column in rows and rows[column].notna().all():
            summary[column] = float(rows[column].mean())
    return summary


def agree(ours: dict[str, Any], reference: dict[str, Any]) -> bool | None:
    """The issue's test at one step: the 95 % CIs of the mean returns overlap, or our mean is inside the
    reference's seed range; ``None`` while either arm has no seed there."""
    if "mean" not in ours or "mean" not in reference:
        return None
    (_, reference_low, reference_high), (our_mean, our_low, our_high) = reference["mean"], ours["mean"]
    overlap = our_low <= reference_high and reference_low <= our_high
    inside = float(np.min(reference["returns"])) <= our_mean <= float(np.max(reference["returns"]))
    return bool(overlap or inside)


def _cell(summary: dict[str, Any], key: str) -> str:
    if key not in summary:
        return "–"
    point, low, high = summary[key]
    return f"{point:.1f} [{low:.1f}, {high:.1f}]"


def markdown(env: str, table: Any, steps: Sequence[int], reps: int) -> str:
    """The results page: an arm per row at each step, then the verdict per algorithm."""
    lines = [
        f"# {env}: our training loop against the reference's",
        "",
        "Return of the deterministic planner (5 episodes per evaluation), per arm and step: the seeds that reached",
        f"the step, their returns, the mean and IQM over seeds with 95 % stratified-bootstrap CIs ({reps} replicates,",
        "seeded), π's return and π's value bias (means over seeds).",
        "",
        "Planner evaluation protocol per arm: "
        + "; ".join(
            f"`{algo}` {'/'.join(sorted(set(rows['protocol'].astype(str))))}" for algo, rows in table.groupby("algo")
        )
        + " (paper: fresh MPPI noise at each decision, as the reference's eval_mode; fixed: "
        "predict(deterministic=True)'s fixed noise).",
        "",
        "| step | arm | seeds | returns | mean [95 % CI] | IQM [95 % CI] | π alone | value bias % |",
        "|---|---|---|---|---|---|---|---|",
    ]
    verdicts: list[str] = []
    for step in steps:
        shown: set[str] = set()  # a reference arm that two pairs share is shown once per step
        for ours_algo, reference_algo, title in arm_pairs(table):
            summaries = {algo: arm_summary(at_step(table, algo, step), reps) for algo in (ours_algo, reference_algo)}
            for algo, summary in summaries.items():
                if algo in shown:
                    continue
                shown.add(algo)
                returns = ", ".join(f"{value:.1f}" for value in summary["returns"]) or "–"
                pi = f"{summary['mean_reward_pi']:.1f}" if "mean_reward_pi" in summary else "–"
                bias = f"{summary['value_bias_pct']:+.1f}" if "value_bias_pct" in summary else "–"
                lines.append(
                    f"| {step} | `{algo}` | {len(summary['seeds'])} | {returns} | {_cell(summary, 'mean')} | "
                    f"{_cell(summary, 'iqm')} | {pi} | {bias} |"
                )
            verdict = agree(summaries[ours_algo], summaries[reference_algo])
            word = {True: "agree", False: "**differ**", None: "not yet measurable"}[verdict]
            counts = len(summaries[ours_algo]["seeds"]), len(summaries[reference_algo]["seeds"])
            if verdict is not None and min(counts) < MIN_SEEDS:
                word += f" (provisional: fewer than {MIN_SEEDS} seeds)"
            seeds = f"{counts[0]} against {counts[1]} seeds"
            verdicts.append(f"| {title} | {step} | {word} | {seeds} |")
    lines += [
        "",
        "Verdict (the two loops agree at a step when the 95 % CIs of their mean returns overlap, or our mean lies",
        "inside the reference's seed range):",
        "",
        "| algorithm | step | our loop and the reference's | seeds (ours against the reference's) |",
        "|---|---|---|---|",
        *verdicts,
        "",
        "Over the run: each seed's mean over its evaluations up to the step (every evaluation holds only 5",
        "episodes, so one evaluation is noisy), then the same statistics and test over seeds:",
        "",
        "| up to step | arm | seeds | per-seed means | mean [95 % CI] | π alone: per-seed means | π alone: mean "
        "[95 % CI] | value bias % | loops: planner, π |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for step in steps:
        shown = set()
        for ours_algo, reference_algo, _ in arm_pairs(table):
            arms = (ours_algo, reference_algo)
            runs = {algo: over_the_run(table, algo, step) for algo in arms}
            summaries = {algo: arm_summary(runs[algo], reps) for algo in arms}
            pis = {algo: arm_summary(runs[algo], reps, column="mean_reward_pi") for algo in arms}
            words = [
                {True: "agree", False: "**differ**", None: "–"}[agree(of[ours_algo], of[reference_algo])]
                for of in (summaries, pis)
            ]
            for algo, summary in summaries.items():
                if algo in shown:
                    continue
                shown.add(algo)
                returns = ", ".join(f"{value:.1f}" for value in summary["returns"]) or "–"
                pi_returns = ", ".join(f"{value:.1f}" for value in pis[algo]["returns"]) or "–"
                bias = f"{summary['value_bias_pct']:+.1f}" if "value_bias_pct" in summary else "–"
                cell = ", ".join(words) if algo == ours_algo else ""
                lines.append(
                    f"| {step} | `{algo}` | {len(summary['seeds'])} | {returns} | {_cell(summary, 'mean')} | "
                    f"{pi_returns} | {_cell(pis[algo], 'mean')} | {bias} | {cell} |"
                )
    lines.append("")
    return "\n".join(lines)


def plot(path: Path, env: str, table: Any) -> None:
    """A panel per algorithm: each loop's mean return over seeds, the seeds' range, and each seed thin."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pairs = arm_pairs(table)
    fig, axes = plt.subplots(1, len(pairs), figsize=(5.5 * len(pairs), 4), sharey=True)
    for ax, (ours_algo, reference_algo, title) in zip(np.atleast_1d(axes), pairs, strict=True):
        for algo, label, color in ((ours_algo, "ours", "C0"), (reference_algo, "reference loop", "C3")):
            rows = table[table["algo"] == algo]
            if rows.empty:
                continue
            for _, run in rows.groupby("seed"):
                ax.plot(run["timesteps"], run["mean_reward"], color=color, alpha=0.25, linewidth=0.8)
            curve = rows.groupby("timesteps")["mean_reward"].agg(["mean", "min", "max"])
            ax.plot(curve.index, curve["mean"], color=color, label=f"{label} ({rows['seed'].nunique()} seeds)")
            ax.fill_between(curve.index, curve["min"], curve["max"], color=color, alpha=0.12)
        ax.set_title(f"{title} on {env}")
        ax.set_xlabel("environment steps")
        ax.legend()
    np.atleast_1d(axes)[0].set_ylabel("planner return")
    fig.tight_layout()
    write_atomically(path, lambda file: fig.savefig(file, format="png", dpi=110))
    plt.close(fig)


def publish(
    env: str,
    paths: Sequence[Path],
    out: Path,
    steps: Sequence[int],
    reps: int = 2000,
    notes: Path | None = None,
    protocol: str | None = None,
) -> str:
    """Write ``evaluations.csv`` (every row of every input), ``learning_curves.png`` and ``results.md`` (the rows of
    :func:`our_protocol`) into ``out``; return the page.

    :param notes: a Markdown file appended to the page (how the runs were made)
    :param protocol: compare our arms' runs of this evaluation protocol (needed where both are in the inputs)
    """
    appendix = notes.read_text() if notes is not None else None
    every_row = load_tables(paths)
    table = our_protocol(every_row, protocol)
    out.mkdir(parents=True, exist_ok=True)
    text = every_row.to_csv(index=False, float_format="%.8g")
    write_atomically(out / "evaluations.csv", lambda file: file.write(text.encode()))
    plot(out / "learning_curves.png", env, table)
    page = markdown(env, table, steps, reps)
    if appendix is not None:
        page += "\n" + appendix.rstrip("\n") + "\n"
    write_atomically(out / "results.md", lambda file: file.write(page.encode()))
    return page


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog=program_name("sb3_tdmpc_pc2.experiments.fidelity"),
        description="Our training loop's runs against the reference's (compare's and reference_loop's "
        "evaluations.csv): one table, the curves side by side, and per algorithm whether they agree.",
    )
    parser.add_argument("--env", required=True, help="the task, for titles")
    parser.add_argument("--evaluations", type=Path, nargs="+", required=True, help="evaluations.csv files")
    parser.add_argument("--out", type=Path, required=True, help="folder for the table, figure and results.md")
    parser.add_argument("--steps", type=int, nargs="+", default=[25000, 50000], help="steps to compare at")
    parser.add_argument("--bootstrap-reps", type=int, default=2000)
    parser.add_argument(
        "--notes",
        type=Path,
        help="a Markdown file appended to results.md: how the runs were made (kept on republishing)",
    )
    parser.add_argument(
        "--protocol",
        choices=("fixed", "paper"),
        default=None,
        help="compare our arms' runs of this planner evaluation protocol (needed where the inputs hold both)",
    )
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> str:
    args = parse_args(argv)
    page = publish(args.env, args.evaluations, args.out, args.steps, args.bootstrap_reps, args.notes, args.protocol)
    print(page)
    return page


def cli() -> None:
    """The console script (``tdmpcpc2-fidelity``): :func:`main`, a bad input (a table of both protocols without
    ``--protocol``, a damaged or missing file) reported without a traceback."""
    try:
        main()
    except ValueError as error:
        raise SystemExit(f"fidelity: error: {error}") from None


if __name__ == "__main__":
    cli()
