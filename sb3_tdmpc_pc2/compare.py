"""Side-by-side runs over seeds as Ray tasks, aggregated with rliable.

``python -m sb3_tdmpc_pc2.compare --env cartpole-swingup --algos tdmpcpc2 tdmpc2 sac ppo --seeds 3 --timesteps 100000``

Every (algo, seed) is a Ray task that runs one isolated process (its own seed, folder and
checkpoints, hyperparameters from the rl-zoo3 configs). A process that dies (or a Ray worker that
is lost) is retried and resumes from its last checkpoint: model, replay buffer and ``VecNormalize``
statistics, written atomically every ``--save-freq`` steps. A finished run is never rerun, so
calling the command again only re-aggregates. ``--address auto`` (or ``HOST:PORT``) joins an existing
Ray cluster, whose nodes must share ``--out``.

Results, in ``--out`` (default ``compare/ENV``):

* ``runs/ALGO/seed_S/``: ``evaluations.csv`` (``timesteps, mean_reward`` and, for the TD-MPC
  family, ``mean_reward_pi, q_estimate, mc_return, value_bias_pct``), ``run.json`` (attempts, the
  step each started from, wall-clock), ``stdout.log``, ``checkpoint/``;
* ``learning_curves.png``: IQM and mean return with 95 % stratified-bootstrap CIs (rliable), with
  published curves from ``--reference DIR`` (``DIR/NAME/ENV.csv`` with columns ``step, reward, seed``);
* ``value_bias.png``: the nominal policy's value bias ``100 (Q - V) / |V|`` and ``Q`` against ``V``;
* ``results.md``: the table of final returns and value biases.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import signal
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

PACKAGE_ROOT = Path(__file__).resolve().parent.parent
TDMPC_ALGOS = ("tdmpcpc2", "tdmpc2")
BIAS_COLUMNS = ("mean_reward_pi", "q_estimate", "mc_return", "value_bias_pct")


@dataclass
class RunSpec:
    """Everything one run needs; stored as ``spec.json`` in its folder."""

    algo: str
    env: str
    seed: int
    timesteps: int
    run_dir: str
    conf_dir: str
    eval_freq: int
    eval_episodes: int
    save_freq: int
    device: str = "auto"
    fault_at: int | None = None  #: testing: kill the process when this run, started fresh, reaches this step


# ---------------------------------------------------------------------------------------------- one run
def _atomic_write(path: Path, write: Callable[[Any], None]) -> None:
    """``write(binary file)`` to a temporary file beside ``path``, then rename it onto ``path``."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as file:
            write(file)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _hyperparams(spec: RunSpec) -> tuple[dict[str, Any], int, dict[str, Any] | None]:
    """Constructor keywords, ``n_envs`` and ``VecNormalize`` keywords (or ``None``) of the zoo entry."""
    from rl_zoo3.exp_manager import ExperimentManager

    manager = ExperimentManager(
        argparse.Namespace(), spec.algo, spec.env, str(Path(spec.run_dir) / "zoo"), config=f"{spec.conf_dir}/{spec.algo}.yml"
    )
    hyperparams, _ = manager.read_hyperparameters()
    hyperparams, *_ = manager._preprocess_hyperparams(hyperparams)
    normalize = dict(manager.normalize_kwargs) if manager.normalize else None
    return hyperparams, manager.n_envs, normalize


def run(spec: RunSpec) -> None:
    """Train one (algo, env, seed), resuming from its checkpoint; write evaluations and ``run.json``."""
    run_dir, ckpt_dir = Path(spec.run_dir), Path(spec.run_dir) / "checkpoint"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    info_path, eval_path = run_dir / "run.json", run_dir / "evaluations.csv"
    info = json.loads(info_path.read_text()) if info_path.exists() else {"attempts": [], "done": False}
    if info["done"]:
        return
    import torch as th
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import VecNormalize, sync_envs_normalization

    from sb3_tdmpc_pc2.callbacks import ValueBiasCallback
    from sb3_tdmpc_pc2.zoo import register

    th.set_num_threads(1)
    register()
    from rl_zoo3.utils import ALGOS

    hyperparams, n_envs, normalize = _hyperparams(spec)
    env = make_vec_env(spec.env, n_envs=n_envs, seed=spec.seed)
    eval_env = make_vec_env(spec.env, n_envs=1, seed=spec.seed + 10_000)
    checkpoint = json.loads((ckpt_dir / "checkpoint.json").read_text()) if (ckpt_dir / "checkpoint.json").exists() else None
    if normalize is not None:
        if checkpoint is not None:
            env = VecNormalize.load(str(ckpt_dir / checkpoint["vecnormalize"]), env)
        else:
            env = VecNormalize(env, **normalize)
        eval_env = VecNormalize(eval_env, training=False, **{**normalize, "norm_reward": False})
    if checkpoint is not None:
        model = ALGOS[spec.algo].load(ckpt_dir / checkpoint["model"], env=env, device=spec.device)
        if checkpoint.get("replay_buffer"):
            model.load_replay_buffer(ckpt_dir / checkpoint["replay_buffer"])
        start = model.num_timesteps
    else:
        model = ALGOS[spec.algo](env=env, seed=spec.seed, device=spec.device, **hyperparams)
        start = 0
    columns = ["timesteps", "mean_reward", *(BIAS_COLUMNS if spec.algo in TDMPC_ALGOS else ())]
    rows = [line for line in eval_path.read_text().splitlines()[1:] if int(line.split(",")[0]) <= start] if start else []
    eval_path.write_text("\n".join([",".join(columns), *rows]) + "\n")  # drop evaluations after the checkpoint
    began, attempt = time.time(), {"start_step": start, "end_step": start, "seconds": 0.0}
    info["attempts"].append(attempt)

    def save_info(steps: int, done: bool = False) -> None:
        attempt.update(end_step=steps, seconds=round(time.time() - began, 2))
        info["done"] = done
        _atomic_write(info_path, lambda file: file.write(json.dumps(info, indent=1).encode()))

    save_info(start)

    class RunCallback(BaseCallback):
        """Evaluate every ``eval_freq`` and checkpoint every ``save_freq`` steps (by total steps)."""

        def _init_callback(self) -> None:
            self.value_bias = None
            if spec.algo in TDMPC_ALGOS:
                self.value_bias = ValueBiasCallback(spec.env, n_eval_episodes=spec.eval_episodes, seed=spec.seed + 20_000)
                self.value_bias.init_callback(self.model)
            self.last = self.model.num_timesteps

        def _crossed(self, freq: int) -> bool:
            return freq > 0 and self.num_timesteps // freq > self.last // freq

        def _on_step(self) -> bool:
            if self._crossed(spec.eval_freq) or self.num_timesteps >= spec.timesteps:
                self.evaluate()
            if self._crossed(spec.save_freq):
                self.checkpoint()
            if spec.fault_at is not None and start == 0 and self.num_timesteps >= spec.fault_at:
                os.kill(os.getpid(), signal.SIGKILL)  # a crash without any clean-up
            self.last = self.num_timesteps
            return True

        def evaluate(self) -> None:
            sync_envs_normalization(self.training_env, eval_env)
            mean, _ = evaluate_policy(self.model, eval_env, spec.eval_episodes, deterministic=True)
            values = [self.num_timesteps, mean]
            if self.value_bias is not None:
                metrics = self.value_bias.evaluate()
                values += [metrics[key] for key in BIAS_COLUMNS]
            with eval_path.open("a") as file:
                file.write(",".join(f"{v:.6g}" if isinstance(v, float) else str(v) for v in values) + "\n")

        def checkpoint(self) -> None:
            steps = self.num_timesteps
            names = {"model": f"model_{steps}.zip", "timesteps": steps}
            _atomic_write(ckpt_dir / names["model"], self.model.save)
            if hasattr(self.model, "replay_buffer"):
                names["replay_buffer"] = f"replay_buffer_{steps}.pkl"
                _atomic_write(ckpt_dir / names["replay_buffer"], self.model.save_replay_buffer)
            vec_normalize = self.model.get_vec_normalize_env()
            if vec_normalize is not None:
                names["vecnormalize"] = f"vecnormalize_{steps}.pkl"
                _atomic_write(ckpt_dir / names["vecnormalize"], lambda file: pickle.dump(vec_normalize, file))
            _atomic_write(ckpt_dir / "checkpoint.json", lambda f: f.write(json.dumps(names).encode()))
            save_info(steps)
            for old in ckpt_dir.iterdir():  # keep only the checkpoint just written
                if old.name not in {"checkpoint.json", *map(str, names.values())}:
                    old.unlink()

    model.learn(spec.timesteps - start, callback=RunCallback(), reset_num_timesteps=start == 0)
    save_info(model.num_timesteps, done=True)


# ---------------------------------------------------------------------------------------------- the grid
def _execute(run_dir: str) -> str:
    """One attempt of a run, in a fresh Python process; raises if the process does not succeed."""
    python_path = os.pathsep.join([str(PACKAGE_ROOT), os.environ.get("PYTHONPATH", "")])
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": python_path}
    with open(Path(run_dir) / "stdout.log", "a") as log:
        code = subprocess.run(
            [sys.executable, "-m", "sb3_tdmpc_pc2.compare", "--worker", run_dir],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env,
        ).returncode
    if code != 0:
        raise RuntimeError(f"run {run_dir} exited with code {code} (see its stdout.log)")
    return run_dir


def run_grid(
    run_dirs: Sequence[str],
    backend: str = "ray",
    address: str | None = None,
    num_cpus: int | None = None,
    max_retries: int = 3,
) -> None:
    """Run every run folder (each holds its ``spec.json``) to completion, retrying failed attempts.

    :param run_dirs: the run folders
    :param backend: ``"ray"`` (tasks on a local or existing Ray cluster) or ``"local"`` (a thread pool
        of subprocesses on this machine)
    :param address: the Ray cluster to join; ``None`` starts a local one
    :param num_cpus: parallel runs (a local Ray instance or pool); ``None``: all cores
    :param max_retries: attempts after the first of a run whose process or worker dies
    """
    if backend == "local":
        def with_retries(run_dir: str) -> str:
            for attempt in range(max_retries + 1):
                try:
                    return _execute(run_dir)
                except RuntimeError:
                    if attempt == max_retries:
                        raise
            raise AssertionError("unreachable")

        with ThreadPoolExecutor(max_workers=num_cpus or os.cpu_count()) as pool:
            list(pool.map(with_retries, run_dirs))
        return
    import ray

    started = not ray.is_initialized()
    if started:
        kwargs: dict[str, Any] = {"address": address, "log_to_driver": False}
        if address is None:
            kwargs.update(num_cpus=num_cpus, include_dashboard=False)
        ray.init(**kwargs)
    try:
        task = ray.remote(num_cpus=1, max_retries=max_retries, retry_exceptions=True)(_execute)
        ray.get([task.remote(run_dir) for run_dir in run_dirs])
    finally:
        if started:
            ray.shutdown()


# ---------------------------------------------------------------------------------------------- results
def load_runs(out: Path, algos: Sequence[str], seeds: Sequence[int]) -> dict[str, dict[str, np.ndarray]]:
    """Per algo: ``timesteps`` (shared by its seeds) and one ``(seeds, steps)`` array per metric."""
    import pandas as pd

    results = {}
    for algo in algos:
        frames = [pd.read_csv(out / "runs" / algo / f"seed_{seed}" / "evaluations.csv") for seed in seeds]
        steps = sorted(set.intersection(*(set(frame["timesteps"]) for frame in frames)))
        frames = [frame.drop_duplicates("timesteps", keep="last").set_index("timesteps").loc[steps] for frame in frames]
        infos = [json.loads((out / "runs" / algo / f"seed_{seed}" / "run.json").read_text()) for seed in seeds]
        seconds = [sum(a["seconds"] for a in info["attempts"]) for info in infos]
        results[algo] = {"timesteps": np.array(steps), "seconds": np.array(seconds)}
        for column in frames[0].columns:  # mean_reward, and the value-bias columns of the TD-MPC family
            results[algo][column] = np.stack([frame[column].to_numpy(dtype=float) for frame in frames])
    return results


def interval_estimates(scores: np.ndarray, reps: int, seed: int = 0) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """IQM and mean over runs of ``scores`` ``(runs, steps)`` per step, with 95 % stratified-bootstrap CIs.

    :return: ``{"iqm": (point (steps,), ci (2, steps)), "mean": ...}``
    """
    from rliable import library, metrics

    n_steps = scores.shape[1]

    def aggregate(x: np.ndarray) -> np.ndarray:  # x: (runs, tasks=1, steps)
        iqm = [metrics.aggregate_iqm(x[..., i]) for i in range(n_steps)]
        return np.array(iqm + [metrics.aggregate_mean(x[..., i]) for i in range(n_steps)])

    with warnings.catch_warnings():  # arch deprecates rliable's `random_state` keyword
        warnings.simplefilter("ignore", FutureWarning)
        points, cis = library.get_interval_estimates(
            {"run": scores[:, None, :]}, aggregate, reps=reps, random_state=np.random.RandomState(seed)
        )
    point, ci = points["run"], cis["run"]
    return {"iqm": (point[:n_steps], ci[:, :n_steps]), "mean": (point[n_steps:], ci[:, n_steps:])}


def load_reference(reference: Path, env: str) -> dict[str, Any]:
    """Published curves ``reference/NAME/ENV.csv`` (columns ``step, reward, seed``) as pandas frames."""
    import pandas as pd

    return {path.parent.name: pd.read_csv(path) for path in sorted(reference.glob(f"*/{env}.csv"))}


def report(out: Path, env: str, results: dict[str, dict[str, np.ndarray]], reps: int, reference: Path | None = None) -> str:
    """Write ``learning_curves.png``, ``value_bias.png`` and ``results.md``; return the Markdown."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    estimates = {algo: interval_estimates(data["mean_reward"], reps) for algo, data in results.items()}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, stat in zip(axes, ("iqm", "mean")):
        for algo, data in results.items():
            point, ci = estimates[algo][stat]
            ax.plot(data["timesteps"], point, label=algo)
            ax.fill_between(data["timesteps"], ci[0], ci[1], alpha=0.25)
        if reference is not None:
            for name, frame in load_reference(reference, env).items():
                curve = frame.groupby("step")["reward"].agg(["mean", "min", "max"])
                ax.plot(curve.index, curve["mean"], "--", label=f"{name} (published)")
                ax.fill_between(curve.index, curve["min"], curve["max"], alpha=0.1)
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
        axes[1].plot(data["timesteps"], data["mc_return"].mean(0), "--", color=line.get_color(), label=f"{algo}: MC return")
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
    text = "\n".join(lines) + "\n"
    (out / "results.md").write_text(text)
    return text


# ---------------------------------------------------------------------------------------------- CLI
def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_tdmpc_pc2.compare", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--env", required=True, help="environment ID, e.g. cartpole-swingup")
    parser.add_argument("--algos", nargs="+", default=["tdmpcpc2", "tdmpc2", "sac", "ppo"])
    parser.add_argument("--seeds", type=int, default=3, help="number of seeds (0 .. N-1)")
    parser.add_argument("--timesteps", type=int, required=True, help="environment steps per run")
    parser.add_argument("--eval-freq", type=int, default=None, help="steps between evaluations (default: timesteps / 10)")
    parser.add_argument("--eval-episodes", type=int, default=5, help="episodes per evaluation (planner and pi)")
    parser.add_argument("--save-freq", type=int, default=None, help="steps between checkpoints (default: eval-freq)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: compare/ENV)")
    parser.add_argument("--conf-dir", type=Path, default=None, help="folder of {algo}.yml (default: zoo_configs)")
    parser.add_argument("--reference", type=Path, default=None, help="published curves: DIR/NAME/ENV.csv")
    parser.add_argument("--backend", choices=["ray", "local"], default="ray", help="Ray tasks or a local process pool")
    parser.add_argument("--address", default=None, help="Ray cluster to join ('auto' or HOST:PORT); default: a local one")
    parser.add_argument("--num-cpus", type=int, default=None, help="parallel runs of a local Ray / pool")
    parser.add_argument("--max-retries", type=int, default=3, help="restarts of a run that dies")
    parser.add_argument("--bootstrap-reps", type=int, default=2000, help="stratified-bootstrap replicates")
    parser.add_argument("--device", default="auto")
    # Testing: "ALGO:SEED:STEP" kills that run's process (SIGKILL) when it reaches STEP, on its first attempt.
    parser.add_argument("--fault-at", default=None, help=argparse.SUPPRESS)
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> str:
    """Run the grid (finished runs are skipped) and write the report; return the Markdown table."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--worker"]:
        run(RunSpec(**json.loads((Path(argv[1]) / "spec.json").read_text())))
        return ""
    args = parse_args(argv)
    from sb3_tdmpc_pc2.zoo import CONFIG_DIR

    out = args.out or Path("compare") / args.env
    eval_freq = args.eval_freq or max(args.timesteps // 10, 1)
    fault = {}
    if args.fault_at:
        algo, seed, step = args.fault_at.split(":")
        fault[(algo, int(seed))] = int(step)
    run_dirs = []
    for algo in args.algos:
        for seed in range(args.seeds):
            run_dir = (out / "runs" / algo / f"seed_{seed}").resolve()
            run_dir.mkdir(parents=True, exist_ok=True)
            spec = RunSpec(
                algo, args.env, seed, args.timesteps, str(run_dir), str((args.conf_dir or CONFIG_DIR).resolve()),
                eval_freq, args.eval_episodes, args.save_freq or eval_freq, args.device,
                fault.get((algo, seed)),
            )
            info = run_dir / "run.json"
            if not (info.exists() and json.loads(info.read_text())["done"]):
                (run_dir / "spec.json").write_text(json.dumps(asdict(spec), indent=1))
                run_dirs.append(str(run_dir))
    if run_dirs:
        run_grid(run_dirs, args.backend, args.address, args.num_cpus, args.max_retries)
    text = report(out, args.env, load_runs(out, args.algos, range(args.seeds)), args.bootstrap_reps, args.reference)
    print(text)
    return text


if __name__ == "__main__":
    main()
