"""Aggregate ``compare`` runs over several tasks with rliable: IQM and mean of normalised returns with 95 %
stratified-bootstrap CIs, the probability that one algorithm improves on another, and the published curve.

``python -m sb3_tdmpc_pc2.experiments.aggregate --tasks walker-walk cheetah-run finger-spin --algos tdmpcpc2 tdmpc2
--step 100000 --reference results/reference --out results/dmc``

Each task's runs are read from ``RUNS_DIR/TASK`` (``compare``'s default ``--out``): its ``runs/`` folders,
or, where they are not kept, the ``evaluations.csv`` that ``compare`` writes beside its report (so
``--runs-dir results`` aggregates the published results). A task found in neither may come from ``--scores``,
the ``scores.json`` of an earlier aggregate at the same ``--step``: its runs' returns there, and the value
bias the earlier table showed (its curves are not in that file, so the IQM-over-steps panel is then left
out). A task enters the aggregate only when every run of every algorithm has been evaluated at ``--step``;
the others are listed as missing, so the command can be rerun while a queue of tasks is still running.
Returns are divided by ``--scale`` (1000, DMControl's maximum return). Writes ``results.md``, ``scores.json``
and ``aggregate.png`` (the interval estimates at ``--step`` and the IQM over the steps every included task
has) into ``--out``. The bootstrap is seeded (``--seed``): the same runs give the same report. Outputs that git
tracks in ``--out`` (the committed ``results/dmc/``) are left alone when the report reproduces them, and are
overwritten with a different report only with ``--force``.

The published reference is ``REFERENCE/PUBLISHED/TASK.csv`` (columns ``step, reward, seed``): its mean over
seeds at ``--step``, per task, and the ratio of an algorithm's IQM to it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sb3_tdmpc_pc2.config_files import resolve_config_path
from sb3_tdmpc_pc2.experiments.evaluations import (
    PROTOCOL_COLUMN,
    DamagedTableError,
    load_reference,
    load_runs,
    positive_int,
    program_name,
    read_evaluations,
)
from sb3_tdmpc_pc2.experiments.statistics import bootstrap, iqm, iqm_note


@dataclass
class TaskScores:
    """One task's returns at the evaluation steps, per algorithm, ``(seeds, steps)``."""

    name: str
    timesteps: dict[str, np.ndarray]
    returns: dict[str, np.ndarray]
    value_bias: dict[str, np.ndarray] = field(default_factory=dict)
    minutes: dict[str, np.ndarray] = field(default_factory=dict)
    #: the IQM over seeds of π's value bias at the step, where only that is known (a task from ``--scores``)
    value_bias_iqm: dict[str, float] = field(default_factory=dict)
    source: str = ""  #: where a task not read from its runs came from

    @property
    def has_curves(self) -> bool:
        return all(len(steps) > 1 for steps in self.timesteps.values())

    def _index(self, algo: str, step: int) -> int:
        return int(np.flatnonzero(self.timesteps[algo] == step)[0])

    def at(self, algo: str, step: int) -> np.ndarray:
        """Returns of every seed at exactly ``step``, ``(seeds,)``."""
        return self.returns[algo][:, self._index(algo, step)]

    def bias_iqm(self, algo: str, step: int) -> float | None:
        """The IQM over seeds of π's value bias (%) at ``step``; ``None`` for an algorithm without it."""
        if algo in self.value_bias:
            return iqm(self.value_bias[algo][:, self._index(algo, step)])
        return self.value_bias_iqm.get(algo)


def load_task(
    runs_dir: Path, task: str, algos: Sequence[str], seeds: int, step: int, protocol: str | None = None
) -> TaskScores | None:
    """The task's scores when every run of every algorithm was evaluated at ``step``; otherwise ``None``.

    :param protocol: of a published ``evaluations.csv`` that holds runs of both protocols, the ones to read
    :raises DamagedTableError: for an ``evaluations.csv`` that cannot be read as written (a row cut off, ...)
    """
    out = runs_dir / task
    folders = [out / "runs" / algo / f"seed_{seed}" for algo in algos for seed in range(seeds)]
    if all((run / "run.json").exists() and (run / "evaluations.csv").exists() for run in folders):
        runs = load_runs(out, algos, range(seeds))
        if protocol is not None and any(set(runs[algo][PROTOCOL_COLUMN]) != {protocol} for algo in algos):
            return None
    elif (out / "evaluations.csv").exists():
        try:
            runs = read_evaluations(out / "evaluations.csv", algos, range(seeds), protocol)
        except DamagedTableError:  # not a task still running: the file is to be mended
            raise
        except ValueError:
            return None
    else:
        return None
    if any(step not in runs[algo]["timesteps"] for algo in algos):
        return None
    return TaskScores(
        task,
        {algo: runs[algo]["timesteps"] for algo in algos},
        {algo: runs[algo]["mean_reward"] for algo in algos},
        {algo: runs[algo]["value_bias_pct"] for algo in algos if "value_bias_pct" in runs[algo]},
        {algo: runs[algo]["seconds"] / 60 for algo in algos},
    )


def missing_reason(
    runs_dir: Path, task: str, algos: Sequence[str], seeds: int, step: int, protocol: str | None = None
) -> str:
    """Why :func:`load_task` found no scores of ``task``, naming the folder it looked in (``RUNS_DIR/TASK``)."""
    out = runs_dir / task
    if not out.is_dir():
        return f"{task}: no folder {out}"
    if not (out / "runs").is_dir() and not (out / "evaluations.csv").exists():
        return f"{task}: {out} holds neither runs/ALGO/seed_N/ nor evaluations.csv"
    folders = [out / "runs" / algo / f"seed_{seed}" for algo in algos for seed in range(seeds)]
    if protocol is not None and all((run / "run.json").exists() for run in folders):
        runs = load_runs(out, algos, range(seeds))
        found = sorted({str(name) for algo in algos for name in runs[algo][PROTOCOL_COLUMN]})
        if found != [protocol]:
            return (
                f"{task}: the runs in {out / 'runs'} were evaluated under protocol {', '.join(found)}, not {protocol}"
            )
    if not (out / "runs").is_dir():
        try:
            read_evaluations(out / "evaluations.csv", algos, range(seeds), protocol)
        except ValueError as error:
            return f"{task}: {error}"
    return f"{task}: in {out}, not every run of {', '.join(algos)} (seeds 0-{seeds - 1}) is evaluated at step {step}"


def _tasks(count: int) -> str:
    return _counted(count, "task")


def _counted(count: int, noun: str) -> str:
    """``"1 task"``, ``"2 tasks"``."""
    return f"{count} {noun}" + ("" if count == 1 else "s")


def load_scores(path: Path, tasks: Sequence[str], algos: Sequence[str], step: int, scale: float) -> list[TaskScores]:
    """``tasks`` as an earlier aggregate's ``scores.json`` holds them at ``step`` (the ones it lacks are skipped).

    :raises ValueError: when the file is of another step or scale, or lacks one of ``algos``
    """
    stored = json.loads(path.read_text())
    if stored["step"] != step or stored["scale"] != scale:
        raise ValueError(
            f"{path} holds scores at step {stored['step']} / {stored['scale']:g}, not at --step {step} / "
            f"--scale {scale:g}: pass the scores.json of an aggregate at the same step and scale."
        )
    absent = [algo for algo in algos if algo not in stored["scores"]]
    if absent:
        raise ValueError(f"{path} has no scores of {', '.join(absent)}; it holds {', '.join(stored['scores'])}.")
    bias = stored.get("value_bias_iqm", {})
    loaded = []
    for task in tasks:
        if task not in stored["tasks"]:
            continue
        column = stored["tasks"].index(task)
        loaded.append(
            TaskScores(
                task,
                {algo: np.array([step]) for algo in algos},
                {
                    algo: np.asarray(stored["scores"][algo], dtype=float)[:, column : column + 1] * scale
                    for algo in algos
                },
                value_bias_iqm={algo: bias[algo][task] for algo in algos if bias.get(algo, {}).get(task) is not None},
                source=str(path),
            )
        )
    return loaded


def published_at(reference: Path | None, name: str, task: str, step: int) -> np.ndarray | None:
    """The published returns of ``name`` on ``task`` at ``step``, one per seed (``None`` without them)."""
    if reference is None:
        return None
    frame = load_reference(reference, task).get(name)
    if frame is None:
        return None
    rewards = frame.loc[frame["step"] == step, "reward"].to_numpy(dtype=float)
    return rewards if rewards.size else None


def aggregate_estimates(scores: dict[str, np.ndarray], reps: int, seed: int = 0) -> dict[str, dict[str, Any]]:
    """IQM and mean over runs and tasks of ``scores[algo]`` ``(runs, tasks)``, with 95 % CIs.

    :return: ``{algo: {"iqm": (point, (low, high)), "mean": (point, (low, high))}}``
    """
    from rliable import metrics

    def both(x: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x)])

    points, cis = bootstrap(scores, both, reps, seed)
    return {
        algo: {
            "iqm": (float(points[algo][0]), (float(cis[algo][0, 0]), float(cis[algo][1, 0]))),
            "mean": (float(points[algo][1]), (float(cis[algo][0, 1]), float(cis[algo][1, 1]))),
        }
        for algo in scores
    }


def probability_of_improvement(
    x: np.ndarray, y: np.ndarray, reps: int, seed: int = 0
) -> tuple[float, tuple[float, float]]:
    """P(X > Y) of runs ``x`` over ``y`` (both ``(runs, tasks)``), averaged over tasks, with its 95 % CI."""
    from rliable import metrics

    points, cis = bootstrap({"pair": (x, y)}, metrics.probability_of_improvement, reps, seed)
    ci = np.asarray(cis["pair"]).ravel()
    return float(np.asarray(points["pair"]).ravel()[0]), (float(ci[0]), float(ci[1]))


def iqm_curve(
    tasks: Sequence[TaskScores], algo: str, scale: float, reps: int, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, Any]:
    """Aggregate IQM over the evaluation steps shared by every task: ``(steps, point, ci (2, steps))``."""
    from rliable import metrics

    steps = np.array(sorted(set.intersection(*(set(task.timesteps[algo].tolist()) for task in tasks))))
    stacked = np.stack(
        [np.stack([task.at(algo, int(s)) for s in steps], -1) for task in tasks],
        axis=1,
    )  # (runs, tasks, steps)
    points, cis = bootstrap(
        {algo: stacked / scale},
        lambda x: np.array([metrics.aggregate_iqm(x[..., i]) for i in range(len(steps))]),
        reps,
        seed,
    )
    return steps, points[algo], cis[algo]


def action_dims(tasks: Sequence[str]) -> dict[str, int | None]:
    """Each task's action dimension, from its registered env (``None`` where it cannot be built)."""
    import gymnasium as gym

    import envs  # noqa: F401 - registers the project's env IDs

    dims: dict[str, int | None] = {}
    for task in tasks:
        try:
            env = gym.make(task)
            shape = env.action_space.shape
            dims[task] = int(np.prod(shape)) if shape else None
            env.close()
        except Exception:  # noqa: BLE001 - a missing optional dependency only drops the column's value
            dims[task] = None
    return dims


def report(
    tasks: Sequence[TaskScores],
    missing: Sequence[str],
    algos: Sequence[str],
    step: int,
    scale: float,
    reps: int,
    out: Path,
    reference: Path | None = None,
    published: str = "tdmpc2",
    dims: dict[str, int | None] | None = None,
    seed: int = 0,
    force: bool = False,
) -> str:
    """Write ``results.md``, ``scores.json`` and ``aggregate.png`` into ``out``; return the Markdown.

    The bootstrap is seeded with ``seed``, so the same runs give the same report. Files of ``out`` that git
    tracks (the committed ``results/dmc/``) are left as they are when the report reproduces them, and are not
    overwritten with other figures unless ``force``.

    :raises TrackedOutputsDiffer: when ``out`` holds git-tracked outputs that this report would change, without
        ``force`` (nothing is written)
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not tasks:
        raise ValueError(
            f"No task has every run evaluated at step {step} yet (missing: {', '.join(missing)}). Run compare on "
            "them first, or pass a --step the runs have reached."
        )
    scores = {algo: np.stack([task.at(algo, step) for task in tasks], axis=1) / scale for algo in algos}
    seeds = scores[algos[0]].shape[0]
    estimates = aggregate_estimates(scores, reps, seed)
    reference_means = {task.name: published_at(reference, published, task.name, step) for task in tasks}
    dims = dims or {}

    def interval(value: tuple[float, tuple[float, float]], digits: int = 3) -> str:
        point, (low, high) = value
        return f"{point:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"

    names = [task.name for task in tasks]
    from_scores = [task for task in tasks if task.source]
    lines = [
        f"# Aggregate over {_tasks(len(tasks))} at {step} steps",
        "",
        f"Tasks: {', '.join(names)}." + (f" Not yet complete (left out): {', '.join(missing)}." if missing else ""),
    ]
    if from_scores:
        lines.append(
            f"The scores at {step} of {', '.join(task.name for task in from_scores)} come from "
            f"{', '.join(sorted({task.source for task in from_scores}))} (an earlier aggregate; their runs are not "
            "on disk, so the figure has no IQM-over-steps panel)."
        )
    lines += [
        f"Returns / {scale:g}; {_counted(seeds, 'seed')} per task; IQM and mean over all runs of all tasks, "
        f"95 % stratified-bootstrap CIs ({reps} replicates, seed {seed}, rliable).",
        "",
        "| algo | IQM | mean |" + (" IQM ÷ published mean |" if reference is not None else ""),
        "|---|---|---|" + ("---|" if reference is not None else ""),
    ]
    available = {name: ref for name, ref in reference_means.items() if ref is not None}
    complete = list(available)
    published_mean = float(np.mean([ref.mean() for ref in available.values()])) / scale if available else None
    for algo in algos:
        ratio = (
            f"{estimates[algo]['iqm'][0] / published_mean:.3f}"
            if published_mean and len(complete) == len(names)
            else "–"
        )
        ratio_cell = f" {ratio} |" if reference is not None else ""
        lines.append(
            f"| {algo} | {interval(estimates[algo]['iqm'])} | {interval(estimates[algo]['mean'])} |{ratio_cell}"
        )
    if published_mean is not None and len(complete) == len(names):
        pooled = np.concatenate([available[name] / scale for name in names])
        runs = _counted(len(pooled), "run")
        lines.append(f"| {published} (published, {runs}) | {iqm(pooled):.3f} | {published_mean:.3f} | 1 |")
    if len(algos) >= 2:
        x, y = algos[0], algos[1]
        improvement = probability_of_improvement(scores[x], scores[y], reps, seed)
        lines += ["", f"P({x} > {y}), averaged over tasks: {interval(improvement)}."]
    lines += [
        "",
        f"Per task (IQM over seeds; {iqm_note(seeds)})"
        + (" and the ratio of each algorithm's IQM to the published mean:" if reference is not None else ":"),
        "",
        "| task | action dim | "
        + " | ".join(
            f"{algo} IQM | {algo} ÷ published | {algo} value bias %"
            if reference is not None
            else f"{algo} IQM | {algo} value bias %"
            for algo in algos
        )
        + (f" | {published} published mean |" if reference is not None else " |"),
        "|---|---|"
        + ("---|---|---|" if reference is not None else "---|---|") * len(algos)
        + ("---|" if reference is not None else ""),
    ]
    ratios: dict[str, list[float]] = {algo: [] for algo in algos}
    for task in tasks:
        ref = reference_means[task.name]
        cells = []
        for algo in algos:
            returns = task.at(algo, step)
            task_iqm = iqm(returns)
            if ref is not None:
                ratios[algo].append(task_iqm / ref.mean())
            bias = task.bias_iqm(algo, step)
            cells += [
                f"{task_iqm:.1f}",
                *([f"{task_iqm / ref.mean():.3f}" if ref is not None else "–"] if reference is not None else []),
                f"{bias:+.1f}" if bias is not None else "–",
            ]
        dim = dims.get(task.name)
        published_cell = (f" {ref.mean():.1f} |" if ref is not None else " – |") if reference is not None else ""
        lines.append(f"| {task.name} | {dim if dim is not None else '–'} | {' | '.join(cells)} |{published_cell}")
    if complete:
        lines += [
            "",
            "Average over tasks of IQM ÷ published mean: "
            + ", ".join(f"{algo} **{np.mean(ratios[algo]):.3f}**" for algo in algos)
            + (
                f" ({len(complete)} of {len(names)} tasks have a published figure)."
                if len(complete) < len(names)
                else "."
            ),
        ]

    text = "\n".join(lines) + "\n"
    stored = json.dumps(
        {
            "step": step,
            "scale": scale,
            "tasks": names,
            "scores": {algo: score.tolist() for algo, score in scores.items()},
            "value_bias_iqm": {algo: {task.name: task.bias_iqm(algo, step) for task in tasks} for algo in algos},
        }
    )
    if not _may_write(out, {"results.md": text, "scores.json": stored}, force, text):
        return text
    out.mkdir(parents=True, exist_ok=True)
    curves = all(task.has_curves for task in tasks)
    fig, axes = plt.subplots(1, 2 if curves else 1, figsize=(11 if curves else 6.5, 4), squeeze=False)
    axes = axes[0]
    labels = list(algos) + ([f"{published} (published mean)"] if published_mean is not None else [])
    for i, algo in enumerate(algos):
        point, (low, high) = estimates[algo]["iqm"]
        axes[0].errorbar([point], [i], xerr=[[point - low], [high - point]], fmt="o", capsize=5)
    if published_mean is not None:
        axes[0].plot([published_mean], [len(algos)], "D", color="k")
    axes[0].set_yticks(range(len(labels)), labels)
    axes[0].set(title=f"IQM of return / {scale:g} at {step} steps, 95% CI", xlabel="normalised return")
    axes[0].title.set_fontsize(10)
    axes[0].grid(alpha=0.3)
    if curves:
        for algo in algos:
            steps, point, ci = iqm_curve(tasks, algo, scale, reps, seed)
            axes[1].plot(steps, point, label=algo)
            axes[1].fill_between(steps, ci[0], ci[1], alpha=0.25)
        if published_mean is not None:
            axes[1].plot([step], [published_mean], "D", color="k", label=f"{published} (published mean)")
        axes[1].set(title=f"IQM over {_tasks(len(tasks))}", xlabel="environment steps", ylabel="normalised return")
        axes[1].grid(alpha=0.3)
        axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "aggregate.png", dpi=120)
    plt.close(fig)

    (out / "results.md").write_text(text)
    (out / "scores.json").write_text(stored)
    return text


#: What :func:`report` writes into its ``out``.
OUTPUTS = ("results.md", "scores.json", "aggregate.png")


class TrackedOutputsDiffer(ValueError):
    """``out`` holds outputs tracked by git that a report would change (``text``: the report not written)."""

    def __init__(self, message: str, text: str):
        super().__init__(message)
        self.text = text


def tracked_outputs(out: Path) -> list[str]:
    """The files of :data:`OUTPUTS` in ``out`` that git tracks (none outside a git work tree, or without git)."""
    if not out.is_dir():
        return []
    try:
        listed = subprocess.run(
            ["git", "-C", str(out), "ls-files", "--", *OUTPUTS], capture_output=True, text=True, timeout=60
        )
    except (OSError, subprocess.SubprocessError):
        return []
    names = {Path(line).name for line in listed.stdout.splitlines()} if listed.returncode == 0 else set()
    return [name for name in OUTPUTS if name in names]


def _may_write(out: Path, texts: dict[str, str], force: bool, report_text: str) -> bool:
    """Whether :func:`report` writes its outputs: always where git tracks none of them; where it does (e.g. the
    committed ``results/dmc/``), not when ``texts`` are what the files hold already (the committed figures,
    reproduced: nothing to rewrite, the figure included), and otherwise only with ``force``.

    :raises TrackedOutputsDiffer: for tracked outputs that would change, without ``force``
    """
    tracked = tracked_outputs(out)
    if not tracked:
        return True
    differ = [name for name, text in texts.items() if not (out / name).is_file() or (out / name).read_text() != text]
    if not differ:
        print(f"aggregate: {out}: the report reproduces the committed {' and '.join(texts)}; nothing rewritten.")
        return False
    if force:
        return True
    raise TrackedOutputsDiffer(
        f"{out} holds {', '.join(tracked)}, tracked by git, and this report changes {' and '.join(differ)}: "
        "pass --force to overwrite them (to regenerate the committed results), or another --out.",
        report_text,
    )


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog=program_name("sb3_tdmpc_pc2.experiments.aggregate"),
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--tasks", nargs="+", required=True, help="env IDs whose runs lie in RUNS_DIR/TASK")
    parser.add_argument("--algos", nargs="+", default=["tdmpcpc2", "tdmpc2"], help="the first two are compared (P)")
    parser.add_argument("--seeds", type=positive_int, default=3, help="number of seeds (0 .. N-1), at least 1")
    parser.add_argument("--step", type=int, default=100_000, help="the evaluation step to aggregate")
    parser.add_argument("--scale", type=float, default=1000.0, help="returns are divided by this (DMC: 1000)")
    parser.add_argument("--runs-dir", type=Path, default=Path("compare"), help="compare's output folders")
    parser.add_argument(
        "--reference",
        type=Path,
        default=None,
        help="published curves: DIR/NAME/TASK.csv; results/reference (TD-MPC2's) is installed with the package",
    )
    parser.add_argument(
        "--scores", type=Path, default=None, help="an earlier aggregate's scores.json for tasks not in RUNS_DIR"
    )
    parser.add_argument("--published", default="tdmpc2", help="the reference NAME to compare with")
    parser.add_argument("--bootstrap-reps", type=int, default=2000, help="stratified-bootstrap replicates")
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of the bootstrap: the same runs and seed give the same CIs"
    )
    parser.add_argument(
        "--force",
        action="store_true",
        help="overwrite outputs in --out that git tracks (e.g. results/dmc/) when the report differs from them",
    )
    parser.add_argument("--no-action-dims", action="store_true", help="do not build the envs for their action dim")
    parser.add_argument(
        "--protocol",
        choices=("fixed", "paper"),
        default=None,
        help="of a published evaluations.csv holding runs of both planner evaluation protocols, the ones to read",
    )
    parser.add_argument("--out", type=Path, required=True, help="where results.md and aggregate.png go")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> str:
    args = parse_args(argv)
    if len(set(args.algos)) != len(args.algos):
        raise ValueError(f"--algos has duplicates: {args.algos}.")
    reference = None
    if args.reference is not None:  # results/reference: the checkout's, or the copy installed with the package
        reference = resolve_config_path(args.reference, "--reference", kind="folder")
    loaded = {
        task: load_task(args.runs_dir, task, args.algos, args.seeds, args.step, args.protocol) for task in args.tasks
    }
    if args.scores is not None:
        absent = [task for task, scores in loaded.items() if scores is None]
        for scores in load_scores(args.scores, absent, args.algos, args.step, args.scale):
            loaded[scores.name] = scores
    tasks = [scores for scores in loaded.values() if scores is not None]
    missing = [task for task, scores in loaded.items() if scores is None]
    reasons = [
        missing_reason(args.runs_dir, task, args.algos, args.seeds, args.step, args.protocol).rstrip(".")
        for task in missing
    ]
    hint = (
        f"aggregate reads each task's runs from RUNS_DIR/TASK (--runs-dir {args.runs_dir}); compare writes them to "
        "its --out (default compare/TASK): pass --runs-dir the folder that holds one TASK folder per task, or run "
        "compare with --out RUNS_DIR/TASK."
    )
    if not tasks:
        raise ValueError(
            f"No task has every run evaluated at step {args.step}: {'; '.join(reasons)}. {hint} Or pass a --step the "
            "runs have reached."
        )
    if missing:
        print(f"aggregate: left out, {'; '.join(reasons)}. {hint}", file=sys.stderr)
    dims = None if args.no_action_dims else action_dims([task.name for task in tasks])
    try:
        text = report(
            tasks,
            missing,
            args.algos,
            args.step,
            args.scale,
            args.bootstrap_reps,
            args.out,
            reference,
            args.published,
            dims,
            args.seed,
            args.force,
        )
    except TrackedOutputsDiffer as error:
        print(error.text)  # the report, not written
        raise
    print(text)
    return text


def cli() -> None:
    """The console script (``tdmpcpc2-aggregate``): :func:`main`, a bad argument reported without a traceback."""
    try:
        main()
    except ValueError as error:
        raise SystemExit(f"aggregate: error: {error}") from None


if __name__ == "__main__":
    cli()
