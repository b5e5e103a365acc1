"""Side-by-side runs over seeds as Ray tasks, aggregated with rliable.

``python -m sb3_tdmpc_pc2.experiments.compare --env cartpole-swingup --algos tdmpcpc2 tdmpc2 sac ppo --seeds 3
--timesteps 100000``

Every (algo, seed) is a Ray task that runs one isolated process (its own seed, folder and
checkpoints, hyperparameters from the rl-zoo3 configs). A process that dies (or a Ray worker that
is lost) is retried and resumes from its last checkpoint: model, replay buffer and ``VecNormalize``
statistics, written atomically every ``--save-freq`` steps and at the end. A finished run is never
rerun, so calling the command again only re-aggregates; called with a larger ``--timesteps``, it
extends the finished runs from their last checkpoint. Other changed settings (the env's config
entry, ``--eval-freq``, ``--eval-episodes``) are refused: each run stores its settings in
``spec.json``. ``--address auto`` (or ``HOST:PORT``) joins an existing Ray cluster, whose nodes must
share ``--out``.

An ``--algos`` entry NAME uses ``CONF_DIR/NAME.yml``. NAME is an algorithm (``tdmpcpc2``, ``sac``, ...)
or a variant whose config names its algorithm in a top-level ``algo:`` key; its runs are labelled and
stored as NAME. A variant either holds its own env entries, or derives them from another config of
the folder: ``base: tdmpcpc2.yml`` and ``hyperparams: {policy_objective: awac}`` (each entry of the
base with these keys set), as ``zoo_configs/awac.yml`` does.

While the grid runs, a line per run reports each attempt's start, each evaluation (steps done of the total,
its return, the time left) and the end.

Evaluations lie on the ``--eval-freq`` grid up to ``--timesteps``, plus one at the last step run.
Off-policy algorithms stop at ``--timesteps``; PPO finishes its last rollout (``n_envs * n_steps``
steps), and the steps it actually ran are reported.

Results, in ``--out`` (default ``compare/ENV``):

* ``runs/NAME/seed_S/``: ``evaluations.csv`` (``timesteps, mean_reward`` and, for the TD-MPC
  family, ``mean_reward_pi, q_estimate, mc_return, value_bias_pct``), ``spec.json`` (the run's
  settings), ``run.json`` (steps run, attempts: the step each started from, its wall-clock and node),
  ``progress.json`` (the current attempt's progress), ``stdout.log`` (the SB3 logger's ``rollout/``,
  ``train/`` and ``eval/`` metrics, every episode for off-policy algorithms), ``final_model.zip`` and
  ``checkpoint/`` (the latest checkpoint only; the replay buffer holds only its filled rows);
* ``learning_curves.png``: IQM and mean return with 95 % stratified-bootstrap CIs (rliable), with
  published curves from ``--reference DIR`` (``DIR/NAME/ENV.csv`` with columns ``step, reward, seed``);
* ``value_bias.png``: the nominal policy's value bias ``100 (Q - V) / |V|`` and ``Q`` against ``V``;
* ``results.md``: the table of final returns and value biases;
* ``evaluations.csv``: every run's evaluations in one table (``algo, seed, timesteps``, the metrics above,
  ``run_seconds``), the data behind the report, small enough to publish beside it. ``aggregate`` reads it
  where the ``runs/`` folders are not kept.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import pickle
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

PACKAGE_ROOT = Path(__file__).resolve().parents[2]
TDMPC_ALGOS = ("tdmpcpc2", "tdmpc2")
BIAS_COLUMNS = ("mean_reward_pi", "q_estimate", "mc_return", "value_bias_pct")
#: A run's progress, rewritten at its start and at each evaluation: attempt, start_step, started (wall-clock),
#: timesteps (requested), steps, time. The driver's :class:`ProgressReporter` reads it with ``evaluations.csv``.
PROGRESS_FILE = "progress.json"
#: The environment variable that tells a run's process where it runs (host, and Ray node), kept in ``run.json``.
NODE_VARIABLE = "SB3_TDMPC_COMPARE_NODE"


@dataclass
class RunSpec:
    """Everything one run needs; stored as ``spec.json`` in its folder."""

    name: str  #: the ``--algos`` entry: label and folder
    algo: str  #: the algorithm (an rl-zoo3 ``ALGOS`` key)
    env: str
    seed: int
    timesteps: int
    run_dir: str
    config: str  #: the rl-zoo3 config file
    hyperparams: dict[str, Any]  #: the config's entry for ``env``, as read (for the settings check)
    eval_freq: int
    eval_episodes: int
    save_freq: int
    device: str = "auto"
    threads: int = 1  #: torch (and OpenMP) threads of the run's process
    fault_at: int | None = None  #: testing: kill the process when this run, started fresh, reaches this step


#: The fields that decide a run's results: a rerun into the same folder must keep them (``timesteps`` may grow).
RESULT_SETTINGS = ("name", "algo", "env", "seed", "hyperparams", "eval_freq", "eval_episodes")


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


def dump_replay_buffer(buffer: Any, file: Any) -> None:
    """Pickle an SB3 replay buffer with only its filled rows.

    A buffer pickles its whole capacity, filled or not (SAC's default 1M-step buffer: 39 MB for Pendulum
    after 1500 steps). Every array whose first axis is the capacity is cut to the rows written so far;
    :func:`restore_replay_buffer` pads them back after loading.
    """
    compact = copy.copy(buffer)
    if not buffer.full:
        cut = [
            key
            for key, value in vars(buffer).items()
            if isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == buffer.buffer_size
        ]
        for key in cut:
            setattr(compact, key, getattr(buffer, key)[: buffer.pos])
        compact._cut_arrays = cut
    pickle.dump(compact, file)


def restore_replay_buffer(buffer: Any) -> None:
    """Pad the arrays that :func:`dump_replay_buffer` cut back to the buffer's capacity (in place)."""
    for key in vars(buffer).pop("_cut_arrays", []):
        rows = getattr(buffer, key)
        full = np.zeros((buffer.buffer_size, *rows.shape[1:]), dtype=rows.dtype)
        full[: len(rows)] = rows
        setattr(buffer, key, full)


def _hyperparams(spec: RunSpec) -> tuple[dict[str, Any], int, dict[str, Any] | None]:
    """Constructor keywords, ``n_envs`` and ``VecNormalize`` keywords (or ``None``) of the zoo entry."""
    import yaml
    from rl_zoo3.exp_manager import ExperimentManager

    zoo_dir = Path(spec.run_dir) / "zoo"
    config = Path(spec.config)
    if _read_yaml(config).get("base") is not None:  # a derived variant: its entry, written out for rl-zoo3
        zoo_dir.mkdir(parents=True, exist_ok=True)
        config = zoo_dir / "config.yml"
        config.write_text(yaml.dump({spec.env: _raw_entry(Path(spec.config), spec.env)}))
    manager = ExperimentManager(argparse.Namespace(), spec.algo, spec.env, str(zoo_dir), config=str(config))
    hyperparams, _ = manager.read_hyperparameters()
    hyperparams, *_ = manager._preprocess_hyperparams(hyperparams)
    normalize = dict(manager.normalize_kwargs) if manager.normalize else None
    return hyperparams, manager.n_envs, normalize


def run(spec: RunSpec) -> None:
    """Train one (algo, env, seed) to ``spec.timesteps``, resuming from its checkpoint; write the
    evaluations, the final checkpoint and model, and ``run.json``."""
    run_dir, ckpt_dir = Path(spec.run_dir), Path(spec.run_dir) / "checkpoint"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    info_path, eval_path = run_dir / "run.json", run_dir / "evaluations.csv"
    info: dict[str, Any] = json.loads(info_path.read_text()) if info_path.exists() else {"attempts": [], "done": False}
    if info["done"]:
        return
    import torch as th
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
    from stable_baselines3.common.vec_env import VecNormalize, sync_envs_normalization

    from sb3_tdmpc_pc2.callbacks import ValueBiasCallback
    from sb3_tdmpc_pc2.zoo import register

    th.set_num_threads(spec.threads)
    register()
    from rl_zoo3.utils import ALGOS

    hyperparams, n_envs, normalize = _hyperparams(spec)
    env = make_vec_env(spec.env, n_envs=n_envs, seed=spec.seed)
    eval_env = make_vec_env(spec.env, n_envs=1, seed=spec.seed + 10_000)
    checkpoint = (
        json.loads((ckpt_dir / "checkpoint.json").read_text()) if (ckpt_dir / "checkpoint.json").exists() else None
    )
    if normalize is not None:
        if checkpoint is not None:
            env = VecNormalize.load(str(ckpt_dir / checkpoint["vecnormalize"]), env)
        else:
            env = VecNormalize(env, **normalize)
        eval_env = VecNormalize(eval_env, training=False, **{**normalize, "norm_reward": False})
    if checkpoint is not None:
        model = ALGOS[spec.algo].load(ckpt_dir / checkpoint["model"], env=env, device=spec.device)
        if checkpoint.get("replay_buffer"):  # written for off-policy models only
            off_policy = cast(OffPolicyAlgorithm, model)
            off_policy.load_replay_buffer(ckpt_dir / checkpoint["replay_buffer"])
            restore_replay_buffer(off_policy.replay_buffer)
        start = model.num_timesteps
    else:
        model = ALGOS[spec.algo](env=env, seed=spec.seed, device=spec.device, **hyperparams)
        start = 0
    tdmpc = spec.algo in TDMPC_ALGOS
    columns = ["timesteps", "mean_reward", *(BIAS_COLUMNS if tdmpc else ())]
    rows = (
        [line for line in eval_path.read_text().splitlines()[1:] if int(line.split(",")[0]) <= start] if start else []
    )
    eval_path.write_text("\n".join([",".join(columns), *rows]) + "\n")  # drop evaluations after the checkpoint
    began = time.time()
    node = os.environ.get(NODE_VARIABLE, socket.gethostname())
    attempt = {"start_step": start, "end_step": start, "seconds": 0.0, "node": node}
    info["attempts"].append(attempt)
    # SB3's logger to stdout (the run's stdout.log): the rollout/ and train/ metrics, and eval/ at evaluations.
    model.set_logger(configure(str(run_dir), ["stdout"]))
    progress = {
        "attempt": len(info["attempts"]),
        "start_step": start,
        "started": began,
        "timesteps": spec.timesteps,
        "steps": start,
        "time": began,
    }
    _atomic_write(run_dir / PROGRESS_FILE, lambda file: file.write(json.dumps(progress).encode()))

    def save_info(steps: int, done: bool = False) -> None:
        attempt.update(end_step=steps, seconds=round(time.time() - began, 2))
        info.update(steps=steps, timesteps_requested=spec.timesteps, done=done)
        _atomic_write(info_path, lambda file: file.write(json.dumps(info, indent=1).encode()))

    save_info(start)

    class RunCallback(BaseCallback):
        """Evaluate on the ``eval_freq`` grid up to ``timesteps`` and checkpoint every ``save_freq`` steps."""

        def _init_callback(self) -> None:
            self.value_bias = None
            if tdmpc:
                self.value_bias = ValueBiasCallback(
                    spec.env, n_eval_episodes=spec.eval_episodes, seed=spec.seed + 20_000
                )
                self.value_bias.init_callback(self.model)
            self.last = self.model.num_timesteps
            self.last_eval = int(rows[-1].split(",")[0]) if rows else -1
            self.last_checkpoint = start if checkpoint is not None else -1

        def _crossed(self, freq: int, until: int | None = None) -> bool:
            """Whether a multiple of ``freq`` (at most ``until``) lies in (the previous step, this step]."""
            point = self.num_timesteps // freq * freq if freq > 0 else 0
            return freq > 0 and point > self.last and (until is None or point <= until)

        def _on_step(self) -> bool:
            if self._crossed(spec.eval_freq, until=spec.timesteps):
                self.evaluate()
            if self._crossed(spec.save_freq):
                self.checkpoint()
            if spec.fault_at is not None and start == 0 and self.num_timesteps >= spec.fault_at:
                os.kill(os.getpid(), signal.SIGKILL)  # a crash without any clean-up
            self.last = self.num_timesteps
            return True

        def finish(self) -> None:
            """After learning: evaluate and checkpoint the last step (unless done there), link the final model."""
            self.num_timesteps = self.model.num_timesteps
            if self.last_eval != self.num_timesteps:
                self.evaluate()
                self.logger.dump(step=self.num_timesteps)  # the last eval/ record, after the last training dump
            if self.last_checkpoint != self.num_timesteps:
                self.checkpoint()
            model_file = ckpt_dir / json.loads((ckpt_dir / "checkpoint.json").read_text())["model"]
            final, tmp = run_dir / "final_model.zip", run_dir / ".final_model.zip.tmp"
            tmp.unlink(missing_ok=True)
            try:
                os.link(model_file, tmp)  # the checkpoint's model, without a second copy on disk
            except OSError:
                tmp.write_bytes(model_file.read_bytes())
            os.replace(tmp, final)

        def evaluate(self) -> None:
            sync_envs_normalization(self.training_env, eval_env)
            mean, _ = evaluate_policy(self.model, eval_env, spec.eval_episodes, deterministic=True)
            values = [self.num_timesteps, mean]
            if self.value_bias is not None:
                metrics = self.value_bias.evaluate()
                values += [metrics[key] for key in BIAS_COLUMNS]
            with eval_path.open("a") as file:
                file.write(",".join(f"{v:.6g}" if isinstance(v, float) else str(v) for v in values) + "\n")
            self.last_eval = self.num_timesteps
            self.logger.record("eval/mean_reward", float(mean))  # type: ignore[arg-type]  # no return_episode_rewards
            progress.update(steps=self.num_timesteps, time=time.time())
            _atomic_write(run_dir / PROGRESS_FILE, lambda file: file.write(json.dumps(progress).encode()))

        def checkpoint(self) -> None:
            steps = self.num_timesteps
            model_name = f"model_{steps}.zip"
            names: dict[str, str | int] = {"model": model_name, "timesteps": steps}
            _atomic_write(ckpt_dir / model_name, self.model.save)
            if hasattr(self.model, "replay_buffer"):
                names["replay_buffer"] = buffer_name = f"replay_buffer_{steps}.pkl"
                buffer = self.model.replay_buffer
                _atomic_write(ckpt_dir / buffer_name, lambda file: dump_replay_buffer(buffer, file))
            vec_normalize = self.model.get_vec_normalize_env()
            if vec_normalize is not None:
                names["vecnormalize"] = normalize_name = f"vecnormalize_{steps}.pkl"
                _atomic_write(ckpt_dir / normalize_name, lambda file: pickle.dump(vec_normalize, file))
            _atomic_write(ckpt_dir / "checkpoint.json", lambda f: f.write(json.dumps(names).encode()))
            save_info(steps)
            self.last_checkpoint = steps
            for old in ckpt_dir.iterdir():  # keep only the checkpoint just written
                if old.name not in {"checkpoint.json", *map(str, names.values())}:
                    old.unlink()

    callback = RunCallback()
    if spec.timesteps > start:
        # Off-policy algorithms dump their metrics every log_interval episodes (SB3's default: 4); every episode here.
        log_interval: dict[str, Any] = {"log_interval": 1} if isinstance(model, OffPolicyAlgorithm) else {}
        model.learn(spec.timesteps - start, callback=callback, reset_num_timesteps=start == 0, **log_interval)
    else:  # resumed after the last step (a crash between the final checkpoint and done)
        callback.init_callback(model)
    callback.finish()
    save_info(model.num_timesteps, done=True)


# ---------------------------------------------------------------------------------------------- the grid
def _execute(run_dir: str) -> str:
    """One attempt of a run, in a fresh Python process; raises if the process does not succeed."""
    threads = json.loads((Path(run_dir) / "spec.json").read_text()).get("threads", 1)
    python_path = os.pathsep.join([str(PACKAGE_ROOT), os.environ.get("PYTHONPATH", "")])
    env = {
        **os.environ,
        "OMP_NUM_THREADS": str(threads),
        "PYTHONPATH": python_path,
        "PYTHONUNBUFFERED": "1",
        NODE_VARIABLE: _node_name(),
    }
    with open(Path(run_dir) / "stdout.log", "a") as log:
        code = subprocess.run(
            [sys.executable, "-m", "sb3_tdmpc_pc2.experiments.compare", "--worker", run_dir],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env,
        ).returncode
    if code != 0:
        raise RuntimeError(f"run {run_dir} exited with code {code} (see its stdout.log)")
    return run_dir


def _node_name() -> str:
    """This machine's host name, with the Ray node's ID when called in a Ray task."""
    name = socket.gethostname()
    ray = sys.modules.get("ray")  # imported only where Ray runs this
    if ray is not None and ray.is_initialized():
        name += f" (Ray node {ray.get_runtime_context().get_node_id()})"
    return name


class ProgressReporter:
    """While the grid runs, print a line per run when an attempt starts, per evaluation (steps done of the total,
    the evaluation's return, an estimate of the time left) and when it finishes.

    It polls each run folder's ``progress.json``, ``evaluations.csv`` and ``run.json`` every ``interval`` seconds
    from a background thread (the folders are shared with the cluster's nodes), so it works with every backend.
    Use it as a context manager: leaving it polls a last time.

    :param run_dirs: the run folders (``.../runs/NAME/seed_S``)
    :param interval: seconds between polls
    :param write: where the lines go
    """

    def __init__(self, run_dirs: Sequence[str], interval: float = 1.0, write: Callable[[str], None] | None = None):
        self.run_dirs, self.interval = [Path(run_dir) for run_dir in run_dirs], interval
        self.write = write or (lambda line: print(line, flush=True))
        self.seen = {run_dir: self._earlier(run_dir) for run_dir in self.run_dirs}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="compare-progress", daemon=True)

    @staticmethod
    def _earlier(run_dir: Path) -> dict[str, Any]:
        """What a run folder already holds from earlier attempts (a run extended or resumed), not to report again."""
        seen: dict[str, Any] = {"attempt": 0, "step": -1, "done": False}
        try:
            seen["attempt"] = json.loads((run_dir / PROGRESS_FILE).read_text())["attempt"]
            seen["step"] = int((run_dir / "evaluations.csv").read_text().splitlines()[-1].split(",")[0])
        except (OSError, ValueError, KeyError, IndexError):  # a new run
            pass
        return seen

    def __enter__(self) -> ProgressReporter:
        self._thread.start()
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self._stop.set()
        self._thread.join()
        self.poll()

    def _loop(self) -> None:
        while not self._stop.wait(self.interval):
            self.poll()

    def poll(self) -> None:
        """Print what happened in every run since the last poll."""
        for run_dir in self.run_dirs:
            try:
                self._poll_run(run_dir)
            except (OSError, ValueError, KeyError, IndexError):  # a file being replaced, or not written yet
                continue

    def _poll_run(self, run_dir: Path) -> None:
        seen, label = self.seen[run_dir], f"{run_dir.parent.name} {run_dir.name}"
        if seen["done"] or not (run_dir / PROGRESS_FILE).exists():
            return
        progress = json.loads((run_dir / PROGRESS_FILE).read_text())
        if progress["attempt"] != seen["attempt"]:
            seen.update(attempt=progress["attempt"], step=progress["start_step"])
            where = f"resumes from step {progress['start_step']}" if progress["start_step"] else "starts"
            self.write(f"compare: {label}: attempt {progress['attempt']} {where} ({progress['timesteps']} steps)")
        total, done_steps = progress["timesteps"], progress["steps"] - progress["start_step"]
        rate = done_steps / max(progress["time"] - progress["started"], 1e-9) if done_steps > 0 else None
        rows = (
            (run_dir / "evaluations.csv").read_text().splitlines()[1:] if (run_dir / "evaluations.csv").exists() else []
        )
        for row in rows:
            step, mean_reward = int(row.split(",")[0]), float(row.split(",")[1])
            if step <= seen["step"]:
                continue
            seen["step"] = step
            left = f", about {_duration(max(total - step, 0) / rate)} left" if rate and step < total else ""
            self.write(
                f"compare: {label}: {step}/{total} steps ({100 * step // max(total, 1)} %), "
                f"eval return {mean_reward:.1f}{left}"
            )
        info = json.loads((run_dir / "run.json").read_text()) if (run_dir / "run.json").exists() else {}
        if info.get("done"):
            seen["done"] = True
            seconds = sum(attempt["seconds"] for attempt in info["attempts"])
            self.write(
                f"compare: {label}: done, {info['steps']} steps in {_duration(seconds)} "
                f"({len(info['attempts'])} attempt{'s' if len(info['attempts']) > 1 else ''})"
            )


def _duration(seconds: float) -> str:
    """``1h02m``, ``3m05s``."""
    minutes, seconds = divmod(int(round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h{minutes:02d}m" if hours else f"{minutes}m{seconds:02d}s"


def run_grid(
    run_dirs: Sequence[str],
    backend: str = "ray",
    address: str | None = None,
    num_cpus: int | None = None,
    max_retries: int = 3,
    threads: int = 1,
) -> None:
    """Run every run folder (each holds its ``spec.json``) to completion, retrying failed attempts.

    :param run_dirs: the run folders
    :param backend: ``"ray"`` (tasks on a local or existing Ray cluster) or ``"local"`` (a thread pool
        of subprocesses on this machine)
    :param address: the Ray cluster to join; ``None`` starts a local one
    :param num_cpus: cores to use (a local Ray instance or pool); ``None``: all cores
    :param max_retries: attempts after the first of a run whose process or worker dies
    :param threads: threads of each run's process; a Ray task reserves as many CPUs, and the local pool
        runs ``num_cpus // threads`` runs at once
    """
    where = (
        "a local process pool"
        if backend == "local"
        else f"the Ray cluster at {address}"
        if address is not None
        else "a local Ray instance"
    )
    print(
        f"compare: {len(run_dirs)} run{'s' if len(run_dirs) > 1 else ''} on {where}; a line per evaluation "
        "below, each run's training log in runs/NAME/seed_S/stdout.log",
        flush=True,
    )
    with ProgressReporter(run_dirs):
        _run_grid(run_dirs, backend, address, num_cpus, max_retries, threads)


def _run_grid(
    run_dirs: Sequence[str], backend: str, address: str | None, num_cpus: int | None, max_retries: int, threads: int
) -> None:
    """The body of :func:`run_grid`, without the progress lines."""
    if backend == "local":

        def with_retries(run_dir: str) -> str:
            for attempt in range(max_retries + 1):
                try:
                    return _execute(run_dir)
                except RuntimeError:
                    if attempt == max_retries:
                        raise
            raise AssertionError("unreachable")

        with ThreadPoolExecutor(max_workers=max(1, (num_cpus or os.cpu_count() or 1) // threads)) as pool:
            list(pool.map(with_retries, run_dirs))
        return
    import ray

    started = not ray.is_initialized()
    if started:
        kwargs: dict[str, Any] = {"address": address, "log_to_driver": False}
        if address is None:
            kwargs.update(num_cpus=num_cpus, include_dashboard=False)
        try:
            ray.init(**kwargs)
        except ConnectionError as error:  # ray.exceptions.AuthenticationError among them
            raise ValueError(
                f'--address {address}: could not join the Ray cluster: {error} (README.md, "Ray cluster", lists the '
                "steps: the same RAY_AUTH_TOKEN, or ~/.ray/auth_token, on every node and here; "
                "or RAY_AUTH_MODE=disabled everywhere on a trusted machine.)"
            ) from error
    try:
        task = ray.remote(num_cpus=threads, max_retries=max_retries, retry_exceptions=True)(_execute)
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
        results[algo] = {
            "timesteps": np.array(steps),
            "seconds": np.array(seconds),
            "steps_run": np.array([info.get("steps", steps[-1]) for info in infos]),
            "steps_requested": np.array([info.get("timesteps_requested", steps[-1]) for info in infos]),
        }
        for column in frames[0].columns:  # mean_reward, and the value-bias columns of the TD-MPC family
            results[algo][column] = np.stack([frame[column].to_numpy(dtype=float) for frame in frames])
    return results


#: The column of the published ``evaluations.csv`` that holds each run's wall-clock seconds (all attempts).
RUN_SECONDS = "run_seconds"


def write_evaluations(path: Path, results: dict[str, dict[str, np.ndarray]]) -> None:
    """Every run's evaluations in one long table, a row per algo, seed and evaluation (``results`` as
    :func:`load_runs` loads seeds ``0 .. N-1``): see :func:`read_evaluations`."""
    import pandas as pd

    frames = []
    for algo, data in results.items():
        metrics = [key for key in ("mean_reward", *BIAS_COLUMNS) if key in data]
        for seed in range(data["mean_reward"].shape[0]):
            frame = pd.DataFrame({key: data[key][seed] for key in metrics})
            frame.insert(0, "timesteps", data["timesteps"])
            frame.insert(0, "seed", seed)
            frame.insert(0, "algo", algo)
            frame[RUN_SECONDS] = float(data["seconds"][seed])
            frames.append(frame)
    text = pd.concat(frames).to_csv(index=False, float_format="%.8g")
    _atomic_write(path, lambda file: file.write(text.encode()))


def read_evaluations(path: Path, algos: Sequence[str], seeds: Sequence[int]) -> dict[str, dict[str, np.ndarray]]:
    """:func:`load_runs`'s arrays from a published ``evaluations.csv`` (:func:`write_evaluations`).

    :raises ValueError: when an algorithm or seed is not in the table
    """
    import pandas as pd

    table = pd.read_csv(path)
    results = {}
    for algo in algos:
        runs = [table[(table["algo"] == algo) & (table["seed"] == seed)] for seed in seeds]
        absent = [seed for seed, run in zip(seeds, runs, strict=True) if run.empty]
        if absent:
            raise ValueError(
                f"{path} has no evaluations of {algo} seed(s) {absent}; it holds {sorted(set(table['algo']))}."
            )
        steps = sorted(set.intersection(*(set(run["timesteps"]) for run in runs)))
        runs = [run.drop_duplicates("timesteps", keep="last").set_index("timesteps").loc[steps] for run in runs]
        metrics = [key for key in ("mean_reward", *BIAS_COLUMNS) if key in table and runs[0][key].notna().all()]
        results[algo] = {
            "timesteps": np.array(steps),
            "seconds": np.array([float(run[RUN_SECONDS].iloc[0]) for run in runs]),
            "steps_run": np.array([steps[-1]] * len(runs)),
            "steps_requested": np.array([steps[-1]] * len(runs)),
        }
        for key in metrics:
            results[algo][key] = np.stack([run[key].to_numpy(dtype=float) for run in runs])
    return results


#: ``{"iqm": (point, ci), "mean": (point, ci)}``, as :func:`interval_estimates` returns them
Estimates = dict[str, tuple[np.ndarray, np.ndarray]]


def bootstrap(
    score_dict: dict[str, Any], aggregate: Callable[..., Any], reps: int, seed: int = 0
) -> tuple[dict[str, Any], dict[str, Any]]:
    """rliable's ``get_interval_estimates`` (95 % stratified-bootstrap CIs), ``seed`` passed as its
    ``random_state``. Point estimates are exact; the CI bounds still vary in the third decimal between calls."""
    from rliable import library

    with warnings.catch_warnings():  # arch deprecates rliable's `random_state` keyword
        warnings.simplefilter("ignore", FutureWarning)
        return library.get_interval_estimates(
            score_dict, aggregate, reps=reps, random_state=np.random.RandomState(seed)
        )


def interval_estimates(scores: np.ndarray, reps: int, seed: int = 0) -> Estimates:
    """IQM and mean over runs of ``scores`` ``(runs, steps)`` per step, with 95 % stratified-bootstrap CIs.

    :return: ``{"iqm": (point (steps,), ci (2, steps)), "mean": ...}``
    """
    from rliable import metrics

    n_steps = scores.shape[1]

    def aggregate(x: np.ndarray) -> np.ndarray:  # x: (runs, tasks=1, steps)
        iqm = [metrics.aggregate_iqm(x[..., i]) for i in range(n_steps)]
        return np.array(iqm + [metrics.aggregate_mean(x[..., i]) for i in range(n_steps)])

    points, cis = bootstrap({"run": scores[:, None, :]}, aggregate, reps, seed)
    point, ci = points["run"], cis["run"]
    return {"iqm": (point[:n_steps], ci[:, :n_steps]), "mean": (point[n_steps:], ci[:, n_steps:])}


def load_reference(reference: Path, env: str) -> dict[str, Any]:
    """Published curves ``reference/NAME/ENV.csv`` (columns ``step, reward, seed``) as pandas frames."""
    import pandas as pd

    return {path.parent.name: pd.read_csv(path) for path in sorted(reference.glob(f"*/{env}.csv"))}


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


# ---------------------------------------------------------------------------------------------- CLI
def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_tdmpc_pc2.experiments.compare",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--env", required=True, help="environment ID, e.g. cartpole-swingup")
    parser.add_argument(
        "--algos",
        nargs="+",
        default=["tdmpcpc2", "tdmpc2", "sac", "ppo"],
        help="algorithms or variants: NAME reads CONF_DIR/NAME.yml, whose algo: key names a variant's algorithm",
    )
    parser.add_argument("--seeds", type=int, default=3, help="number of seeds (0 .. N-1)")
    parser.add_argument("--timesteps", type=int, required=True, help="environment steps per run")
    parser.add_argument(
        "--eval-freq", type=int, default=None, help="steps between evaluations (default: timesteps / 10)"
    )
    parser.add_argument("--eval-episodes", type=int, default=5, help="episodes per evaluation (planner and pi)")
    parser.add_argument("--save-freq", type=int, default=None, help="steps between checkpoints (default: eval-freq)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: compare/ENV)")
    parser.add_argument("--conf-dir", type=Path, default=None, help="folder of NAME.yml (default: zoo_configs)")
    parser.add_argument("--reference", type=Path, default=None, help="published curves: DIR/NAME/ENV.csv")
    parser.add_argument("--backend", choices=["ray", "local"], default="ray", help="Ray tasks or a local process pool")
    parser.add_argument(
        "--address", default=None, help="Ray cluster to join ('auto' or HOST:PORT); default: a local one"
    )
    parser.add_argument("--num-cpus", type=int, default=None, help="cores of a local Ray / pool (default: all)")
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch threads per run (default: cores / parallel runs, at least 1; 1 on a cluster)",
    )
    parser.add_argument("--max-retries", type=int, default=3, help="restarts of a run that dies")
    parser.add_argument("--bootstrap-reps", type=int, default=2000, help="stratified-bootstrap replicates")
    parser.add_argument(
        "--report-steps",
        type=int,
        nargs="*",
        default=[],
        help="also tabulate the results at these steps (e.g. 25000 50000 100000)",
    )
    parser.add_argument("--device", default="auto")
    # Testing: "NAME:SEED:STEP" kills that run's process (SIGKILL) when it reaches STEP, on its first attempt.
    parser.add_argument("--fault-at", default=None, help=argparse.SUPPRESS)
    return parser.parse_args(argv)


def resolve_algos(names: Sequence[str], conf_dir: Path) -> dict[str, tuple[str, Path]]:
    """``{NAME: (algorithm, config file)}`` for the ``--algos`` entries.

    NAME reads ``conf_dir/NAME.yml``; the algorithm is the file's top-level ``algo:`` key, or NAME itself.

    :raises ValueError: for a missing config file, or an algorithm that rl-zoo3 does not know
    """
    from sb3_tdmpc_pc2.zoo import register

    register()
    from rl_zoo3.utils import ALGOS

    resolved = {}
    for name in names:
        config = conf_dir / f"{name}.yml"
        if not config.is_file():
            raise ValueError(
                f"--algos {name}: no config {config}. Give the name of a file in {conf_dir} (without .yml), "
                "or pass --conf-dir."
            )
        algo = _read_yaml(config).get("algo", name)
        if algo not in ALGOS:
            where = (
                f"{config} says algo: {algo}"
                if algo != name
                else f"{name} is not an algorithm and {config} has no algo: key"
            )
            raise ValueError(f"--algos {name}: {where}. Name one of {sorted(ALGOS)} in a top-level `algo:` key.")
        resolved[name] = (algo, config.resolve())
    return resolved


def check_reference(reference: Path, env: str) -> None:
    """Refuse a ``--reference`` folder that is missing or has no ``NAME/ENV.csv`` for ``env``."""
    if not reference.is_dir():
        raise ValueError(
            f"--reference {reference}: no such folder. It must hold NAME/{env}.csv files "
            "(columns step, reward, seed), e.g. results/reference/tdmpc2/cartpole-swingup.csv."
        )
    if not list(reference.glob(f"*/{env}.csv")):
        found = sorted(str(path.relative_to(reference)) for path in reference.glob("*/*.csv"))[:10]
        raise ValueError(
            f"--reference {reference} has no NAME/{env}.csv (found: {', '.join(found) or 'no CSV'}). "
            "Leave --reference out for this env, or add the published curve."
        )


def _read_yaml(path: Path) -> dict[str, Any]:
    import yaml

    return yaml.load(path.read_text(), Loader=yaml.UnsafeLoader) or {}


def _raw_entry(config: Path, env: str) -> dict[str, Any]:
    """The config's entry for ``env``; for a derived variant, the base's entry with the variant's keys set."""
    data = _read_yaml(config)
    if data.get("base") is not None:
        base = config.parent / data["base"]
        if not base.is_file():
            raise ValueError(f"{config} derives from base: {data['base']}, but there is no {base}.")
        entry = dict(_raw_entry(base, env))
        entry.update(data.get("hyperparams") or {})
        return entry
    if env not in data:
        raise ValueError(f"{config} has no entry for {env}: add one (e.g. `{env}: {{<<: *default}}`).")
    return data[env]


def _entry(config: Path, env: str) -> dict[str, Any]:
    """The config's entry for ``env``, as plain JSON data (the settings a run is checked against)."""
    return json.loads(json.dumps(_raw_entry(config, env), default=repr))


def plan_run(spec: RunSpec) -> str:
    """What a run folder needs for ``spec``: ``"run"`` (new, unfinished, or finished and extended to a larger
    ``timesteps``) or ``"done"``. Writes nothing.

    :raises ValueError: when the folder holds a run with other settings, or asked for more steps
    """
    run_dir = Path(spec.run_dir)
    info_path = run_dir / "run.json"
    if not info_path.exists():
        return "run"
    info = json.loads(info_path.read_text())
    stored = json.loads((run_dir / "spec.json").read_text()) if (run_dir / "spec.json").exists() else {}
    changed = [
        f"{key}: stored {stored.get(key)!r}, now {getattr(spec, key)!r}"
        for key in RESULT_SETTINGS
        if stored.get(key) != getattr(spec, key)
    ]
    if changed:
        raise ValueError(
            f"{run_dir} holds a run with other settings ({'; '.join(changed)}). Rerun with its settings "
            "(a larger --timesteps extends it), or use another --out."
        )
    if stored.get("timesteps", 0) > spec.timesteps:
        raise ValueError(
            f"{run_dir} holds a run of --timesteps {stored['timesteps']}, more than {spec.timesteps}. "
            f"Pass --timesteps {stored['timesteps']} or more (more extends it), or use another --out."
        )
    steps = info.get("steps", 0)
    return "done" if info["done"] and steps >= spec.timesteps else "run"


def prepare_run(spec: RunSpec) -> None:
    """Write ``spec`` into its folder and reopen a finished run that is to be extended."""
    run_dir = Path(spec.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "spec.json").write_text(json.dumps(asdict(spec), indent=1))
    info_path = run_dir / "run.json"
    if info_path.exists():
        info = json.loads(info_path.read_text())
        if info["done"]:
            info["done"] = False  # extend from the final checkpoint
            _atomic_write(info_path, lambda file: file.write(json.dumps(info, indent=1).encode()))


def default_threads(num_cpus: int | None, parallel_runs: int, cluster: bool) -> int:
    """Threads per run: the cores shared among the runs that execute at once (1 on a cluster)."""
    if cluster:
        return 1
    cores = num_cpus or os.cpu_count() or 1
    return max(1, cores // max(1, min(parallel_runs, cores)))


def main(argv: Sequence[str] | None = None) -> str:
    """Run the grid (finished runs are skipped, extended or refused) and write the report; return the Markdown.

    :raises ValueError: for a bad ``--algos`` or ``--reference``, or an ``--out`` holding runs with other settings
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--worker"]:
        run(RunSpec(**json.loads((Path(argv[1]) / "spec.json").read_text())))
        return ""
    args = parse_args(argv)
    from sb3_tdmpc_pc2.zoo import CONFIG_DIR

    if args.reference is not None:
        check_reference(args.reference, args.env)
    algos = resolve_algos(args.algos, args.conf_dir or CONFIG_DIR)
    out = args.out or Path("compare") / args.env
    eval_freq = args.eval_freq or max(args.timesteps // 10, 1)
    n_runs = len(algos) * args.seeds
    threads = args.threads or default_threads(args.num_cpus, n_runs, cluster=args.address is not None)
    fault = {}
    if args.fault_at:
        name, seed, step = args.fault_at.split(":")
        fault[(name, int(seed))] = int(step)
    specs = [
        RunSpec(
            name,
            algo,
            args.env,
            seed,
            args.timesteps,
            str((out / "runs" / name / f"seed_{seed}").resolve()),
            str(config),
            _entry(config, args.env),
            eval_freq,
            args.eval_episodes,
            args.save_freq or eval_freq,
            args.device,
            threads,
            fault.get((name, seed)),
        )
        for name, (algo, config) in algos.items()
        for seed in range(args.seeds)
    ]
    plans = [plan_run(spec) for spec in specs]  # every folder checked before any is written
    run_dirs = []
    for spec, plan in zip(specs, plans, strict=True):
        if plan == "run":
            prepare_run(spec)
            run_dirs.append(spec.run_dir)
    if run_dirs:
        run_grid(run_dirs, args.backend, args.address, args.num_cpus, args.max_retries, threads)
    text = report(
        out,
        args.env,
        load_runs(out, list(algos), range(args.seeds)),
        args.bootstrap_reps,
        args.reference,
        args.report_steps,
    )
    print(text)
    return text


if __name__ == "__main__":
    try:
        main()
    except ValueError as error:
        raise SystemExit(f"compare: error: {error}") from None
