"""``compare``'s report: the learning curves and value bias figures, and the Markdown table of results.

Written into ``--out``: ``learning_curves.png``, ``value_bias.png``, ``results.md`` and ``evaluations.csv``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_tdmpc_pc2.experiments.evaluations import load_reference, write_evaluations
from sb3_tdmpc_pc2.experiments.statistics import Estimates, interval_estimates


def report(
    out: Path,
    env: str,
    results: dict[str, dict[str, np.ndarray]],
    reps: int,
    reference: Path | None = None,
    report_steps: Sequence[int] = (),
) -> str:
    """Write ``learning_curves.png``, ``value_bias.png``, ``results.md`` and ``evaluations.csv``; return the
    Markdown.

    :param report_steps: also tabulate IQM, mean and value bias at these steps (the last evaluation at or
        before each), beside the published curves' mean there
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    estimates = {algo: interval_estimates(data["mean_reward"], reps) for algo, data in results.items()}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, stat in zip(axes, ("iqm", "mean"), strict=True):
        for algo, data in results.items():
            point, ci = estimates[algo][stat]
            ax.plot(data["timesteps"], point, label=algo)
            ax.fill_between(data["timesteps"], ci[0], ci[1], alpha=0.25)
        if reference is not None:
            last = max(int(data["timesteps"][-1]) for data in results.values())
            for name, frame in load_reference(reference, env).items():
                curve = frame.groupby("step")["reward"].agg(["mean", "min", "max"])
                curve = curve[curve.index <= last]  # the published curve over the steps run here
                if len(curve) >= 5:
                    ax.plot(curve.index, curve["mean"], "--", label=f"{name} (published)")
                    ax.fill_between(curve.index, curve["min"], curve["max"], alpha=0.1)
                else:  # a few published points: markers with the seeds' range, no line implied between them
                    spread = [curve["mean"] - curve["min"], curve["max"] - curve["mean"]]
                    ax.errorbar(
                        curve.index,
                        curve["mean"],
                        yerr=spread,
                        fmt="D",
                        capsize=4,
                        label=f"{name} (published, mean and range)",
                    )
        ax.set(title=f"{env}: {stat.upper() if stat == 'iqm' else 'mean'} return, 95% CI", xlabel="environment steps")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("episode return")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "learning_curves.png", dpi=120)
    plt.close(fig)

    biased = {algo: data for algo, data in results.items() if "value_bias_pct" in data}
    bias = {algo: interval_estimates(data["value_bias_pct"], reps) for algo, data in biased.items()}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for algo, data in biased.items():
        point, ci = bias[algo]["iqm"]
        (line,) = axes[0].plot(data["timesteps"], point, label=algo)
        axes[0].fill_between(data["timesteps"], ci[0], ci[1], alpha=0.25)
        axes[1].plot(data["timesteps"], data["q_estimate"].mean(0), color=line.get_color(), label=f"{algo}: Q estimate")
        axes[1].plot(
            data["timesteps"], data["mc_return"].mean(0), "--", color=line.get_color(), label=f"{algo}: MC return"
        )
    axes[0].axhline(0.0, color="k", lw=0.8)
    axes[0].set(title=f"{env}: value bias of pi (IQM, 95% CI)", xlabel="environment steps", ylabel="(Q - V) / |V|  [%]")
    axes[1].set(title="Q(s0, pi(s0)) vs discounted return (mean)", xlabel="environment steps")
    for ax in axes:
        ax.grid(alpha=0.3)
        if biased:
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "value_bias.png", dpi=120)
    plt.close(fig)

    def fmt(point: np.ndarray, ci: np.ndarray) -> str:
        return f"{point[-1]:.1f} [{ci[0, -1]:.1f}, {ci[1, -1]:.1f}]"

    lines = [
        f"# {env}",
        "",
        "Final evaluation (deterministic, planner for the TD-MPC family); 95 % stratified-bootstrap CIs over seeds.",
        "",
        *_protocol_lines(results),
        "| algo | seeds | steps | IQM return | mean return | pi's return (mean) | value bias % (IQM) | min / run |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for algo, data in results.items():
        pi_return = f"{data['mean_reward_pi'][:, -1].mean():.1f}" if algo in biased else "-"
        value_bias = fmt(*bias[algo]["iqm"]) if algo in biased else "-"
        lines.append(
            f"| {algo} | {data['mean_reward'].shape[0]} | {data['timesteps'][-1]} | {fmt(*estimates[algo]['iqm'])} | "
            f"{fmt(*estimates[algo]['mean'])} | {pi_return} | {value_bias} | {data['seconds'].mean() / 60:.1f} |"
        )
    if report_steps:
        lines += steps_table(
            results, estimates, bias, report_steps, load_reference(reference, env) if reference else {}
        )
    overshoots = [
        f"{algo} ran {data['steps_run'].max()} steps for --timesteps {data['steps_requested'].max()}"
        for algo, data in results.items()
        if (data["steps_run"] > data["steps_requested"]).any()
    ]
    if overshoots:
        lines += ["", f"Steps are those run: {'; '.join(overshoots)} (it stops only at the end of a rollout)."]
    text = "\n".join(lines) + "\n"
    (out / "results.md").write_text(text)
    write_evaluations(out / "evaluations.csv", results)
    return text


def steps_table(
    results: dict[str, dict[str, np.ndarray]],
    estimates: dict[str, Estimates],
    bias: dict[str, Estimates],
    steps: Sequence[int],
    published: dict[str, Any],
) -> list[str]:
    """Markdown rows of IQM and mean return [95 % CI] and value bias at each of ``steps``, per algorithm."""
    lines = [
        "",
        "At selected steps (the last evaluation at or before each; 95 % stratified-bootstrap CIs):",
        "",
        "| algo | step | IQM return | mean return | value bias % (IQM) |",
        "|---|---|---|---|---|",
    ]

    def cell(point: np.ndarray, ci: np.ndarray, i: int) -> str:
        return f"{point[i]:.1f} [{ci[0, i]:.1f}, {ci[1, i]:.1f}]"

    for algo, data in results.items():
        for step in steps:
            at = np.flatnonzero(data["timesteps"] <= step)
            if at.size == 0:
                continue
            i = int(at[-1])
            label = str(step) if data["timesteps"][i] == step else f"{step} (at {data['timesteps'][i]})"
            value_bias = cell(*bias[algo]["iqm"], i) if algo in bias else "-"
            lines.append(
                f"| {algo} | {label} | {cell(*estimates[algo]['iqm'], i)} | {cell(*estimates[algo]['mean'], i)} "
                f"| {value_bias} |"
            )
    for name, frame in published.items():
        for step in steps:
            rewards = frame.loc[frame["step"] == step, "reward"]
            if len(rewards):
                lines.append(
                    f"| {name} (published, {len(rewards)} seeds) | {step} | – | {rewards.mean():.1f} "
                    f"[{rewards.min():.1f}, {rewards.max():.1f}] (min, max) | – |"
                )
    return lines


def _protocol_lines(results: dict[str, dict[str, np.ndarray]]) -> list[str]:
    """A line naming the planner's evaluation protocol of the TD-MPC runs (``evaluations.csv``'s ``protocol``)."""
    from sb3_tdmpc_pc2.evaluation import PROTOCOLS

    names = sorted({str(name) for data in results.values() for name in data.get("protocol", ())} - {"deterministic"})
    if not names:
        return []
    described = "; ".join(f"{name}: {PROTOCOLS.get(name, name)}" for name in names)
    return [f"Planner evaluation protocol: {described}.", ""]
