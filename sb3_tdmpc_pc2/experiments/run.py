"""One run of ``compare``'s grid: an (algo, env, seed) trained in its own folder, with checkpoints and resume.

A run's folder holds ``spec.json`` (its :class:`RunSpec`), ``run.json`` (steps run, attempts), ``progress.json``,
``evaluations.csv``, ``stdout.log``, ``checkpoint/`` (model, replay buffer and ``VecNormalize`` statistics, written
atomically) and ``final_model.zip``. :func:`plan_run` and :func:`prepare_run` check and set up a folder before the
grid runs; :func:`run` is what the run's process executes, from its last checkpoint.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import pickle
import signal
import socket
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from sb3_tdmpc_pc2.atomic import write_atomically
from sb3_tdmpc_pc2.evaluation import protocol
from sb3_tdmpc_pc2.experiments.configs import _raw_entry, _read_yaml
from sb3_tdmpc_pc2.experiments.evaluations import BIAS_COLUMNS, PROTOCOL_COLUMN
from sb3_tdmpc_pc2.saving import dump_replay_buffer, restore_replay_buffer

if TYPE_CHECKING:
    from sb3_tdmpc_pc2.lockstep import Lockstep

TDMPC_ALGOS = ("tdmpcpc2", "tdmpc2")
#: A run's progress, rewritten at its start and at each evaluation: attempt, start_step, started (wall-clock),
#: timesteps (requested), steps, time, history (steps and time at the start and at each evaluation) and
#: learning_starts (the random steps, which the time-left estimate leaves out). The driver's
#: :class:`ProgressReporter` reads it with ``evaluations.csv``.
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
    #: how the planner is evaluated (:mod:`sb3_tdmpc_pc2.evaluation`); runs made before it was recorded: "fixed"
    eval_protocol: str = "paper"


#: The fields that decide a run's results: a rerun into the same folder must keep them (``timesteps`` may grow).
RESULT_SETTINGS = ("name", "algo", "env", "seed", "hyperparams", "eval_freq", "eval_episodes", "eval_protocol")
#: What a ``spec.json`` without a setting made: the evaluations of runs from before ``eval_protocol`` was a setting
#: used ``predict(deterministic=True)``'s fixed noise.
SETTING_DEFAULTS_BEFORE = {"eval_protocol": "fixed"}


def _hyperparams(spec: RunSpec) -> tuple[dict[str, Any], int, dict[str, Any] | None]:
    """Constructor keywords, ``n_envs`` and ``VecNormalize`` keywords (or ``None``) of the zoo entry."""
    import yaml
    from rl_zoo3.exp_manager import ExperimentManager

    zoo_dir = Path(spec.run_dir) / "zoo"
    config = Path(spec.config)
    data = _read_yaml(config)
    if data.get("base") is not None or spec.env not in data:  # a derived variant's entry, or an alias's: for rl-zoo3
        zoo_dir.mkdir(parents=True, exist_ok=True)
        config = zoo_dir / "config.yml"
        config.write_text(yaml.dump({spec.env: _raw_entry(Path(spec.config), spec.env)}))
    manager = ExperimentManager(argparse.Namespace(), spec.algo, spec.env, str(zoo_dir), config=str(config))
    hyperparams, _ = manager.read_hyperparameters()
    hyperparams, *_ = manager._preprocess_hyperparams(hyperparams)
    hyperparams.setdefault("verbose", 1)  # learn's compile and burst lines, which the grid repeats (rl-zoo3's default)
    normalize = dict(manager.normalize_kwargs) if manager.normalize else None
    return hyperparams, manager.n_envs, normalize


def run(spec: RunSpec, pack: Lockstep | None = None, seed_index: int = 0) -> None:
    """Train one (algo, env, seed) to ``spec.timesteps``, resuming from its checkpoint; write the
    evaluations, the final checkpoint and model, and ``run.json``.

    :param pack: the :class:`~sb3_tdmpc_pc2.lockstep.Lockstep` this run is seed ``seed_index`` of (its model's
        plans and updates run with the other seeds'; :func:`run_pack` passes them), or ``None`` alone
    """
    run_dir, ckpt_dir = Path(spec.run_dir), Path(spec.run_dir) / "checkpoint"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    info_path, eval_path = run_dir / "run.json", run_dir / "evaluations.csv"
    info: dict[str, Any] = json.loads(info_path.read_text()) if info_path.exists() else {"attempts": [], "done": False}
    if info["done"]:
        return
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.logger import HumanOutputFormat, Logger, configure
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
    from stable_baselines3.common.vec_env import VecNormalize, sync_envs_normalization

    from sb3_tdmpc_pc2.callbacks import ValueBiasCallback
    from sb3_tdmpc_pc2.presets import choose_threads
    from sb3_tdmpc_pc2.zoo import register

    choose_threads(spec.threads)  # --threads is the user's choice: learn keeps it, even at torch's default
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
    if pack is not None:
        pack.join(seed_index, model)
    tdmpc = spec.algo in TDMPC_ALGOS
    columns = ["timesteps", "mean_reward", *(BIAS_COLUMNS if tdmpc else ()), PROTOCOL_COLUMN]
    protocol_name = spec.eval_protocol if tdmpc else "deterministic"
    lines = eval_path.read_text().splitlines() if start and eval_path.exists() else []
    rows = [line for line in lines[1:] if int(line.split(",")[0]) <= start]
    if lines and PROTOCOL_COLUMN not in lines[0].split(","):  # made before the column: "fixed" noise
        rows = [f"{row},{'fixed' if tdmpc else protocol_name}" for row in rows]
    eval_path.write_text("\n".join([",".join(columns), *rows]) + "\n")  # drop evaluations after the checkpoint
    began = time.time()
    node = os.environ.get(NODE_VARIABLE, socket.gethostname())
    attempt: dict[str, Any] = {"start_step": start, "end_step": start, "seconds": 0.0, "node": node}
    if pack is not None:
        attempt["pack"] = {"size": pack.size, "index": seed_index, "runs": pack.names}
    info["attempts"].append(attempt)
    # SB3's logger to stdout (the run's stdout.log): the rollout/ and train/ metrics, and eval/ at evaluations. A
    # pack's process has one stdout for its seeds, so each seed writes its own stdout.log.
    if pack is None:
        model.set_logger(configure(str(run_dir), ["stdout"]))
    else:
        log_file = (run_dir / "stdout.log").open("a", buffering=1)
        model.set_logger(Logger(str(run_dir), [HumanOutputFormat(log_file)]))
    progress: dict[str, Any] = {
        "attempt": len(info["attempts"]),
        "start_step": start,
        "started": began,
        "timesteps": spec.timesteps,
        "steps": start,
        "time": began,
        "history": [[start, began]],  # (steps, time) at the start and at each evaluation: the time-left estimate
        "learning_starts": int(getattr(model, "learning_starts", 0) or 0),  # random steps: not timed as training
    }
    write_atomically(run_dir / PROGRESS_FILE, lambda file: file.write(json.dumps(progress).encode()))

    def save_info(steps: int, done: bool = False) -> None:
        attempt.update(end_step=steps, seconds=round(time.time() - began, 2))
        info.update(steps=steps, timesteps_requested=spec.timesteps, done=done)
        write_atomically(info_path, lambda file: file.write(json.dumps(info, indent=1).encode()))

    save_info(start)

    class RunCallback(BaseCallback):
        """Evaluate on the ``eval_freq`` grid up to ``timesteps`` and checkpoint every ``save_freq`` steps.

        A checkpoint is written when the step that crossed a multiple of ``save_freq`` is complete: at the start of
        the next rollout (or after ``learn``), once SB3 has stored that step's transition and run its updates. Written
        in ``_on_step``, it came before the step's transition reached the replay buffer: each checkpoint was one
        transition short, and each resume lost one.
        """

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
            self.checkpoint_due = False

        def _crossed(self, freq: int, until: int | None = None) -> bool:
            """Whether a multiple of ``freq`` (at most ``until``) lies in (the previous step, this step]."""
            point = self.num_timesteps // freq * freq if freq > 0 else 0
            return freq > 0 and point > self.last and (until is None or point <= until)

        def _on_step(self) -> bool:
            if self._crossed(spec.eval_freq, until=spec.timesteps):
                self.evaluate()
            if self._crossed(spec.save_freq):
                self.checkpoint_due = True  # written once this step is complete (_on_rollout_start, finish)
            if spec.fault_at is not None and start == 0 and self.num_timesteps >= spec.fault_at:
                os.kill(os.getpid(), signal.SIGKILL)  # a crash without any clean-up
            self.last = self.num_timesteps
            return True

        def _on_rollout_start(self) -> None:
            if self.checkpoint_due:
                self.num_timesteps = self.model.num_timesteps
                self.checkpoint()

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
            with protocol(self.model, spec.eval_protocol):
                mean, _ = evaluate_policy(self.model, eval_env, spec.eval_episodes, deterministic=True)
            values: list[Any] = [self.num_timesteps, mean]
            if self.value_bias is not None:
                metrics = self.value_bias.evaluate()
                values += [metrics[key] for key in BIAS_COLUMNS]
            values.append(protocol_name)
            with eval_path.open("a") as file:
                file.write(",".join(f"{v:.6g}" if isinstance(v, float) else str(v) for v in values) + "\n")
            self.last_eval = self.num_timesteps
            self.logger.record("eval/mean_reward", float(mean))  # type: ignore[arg-type]  # no return_episode_rewards
            progress.update(steps=self.num_timesteps, time=time.time())
            progress["history"].append([progress["steps"], progress["time"]])
            write_atomically(run_dir / PROGRESS_FILE, lambda file: file.write(json.dumps(progress).encode()))

        def checkpoint(self) -> None:
            steps = self.num_timesteps
            model_name = f"model_{steps}.zip"
            names: dict[str, str | int] = {"model": model_name, "timesteps": steps}
            write_atomically(ckpt_dir / model_name, self.model.save)
            if hasattr(self.model, "replay_buffer"):
                names["replay_buffer"] = buffer_name = f"replay_buffer_{steps}.pkl"
                buffer = self.model.replay_buffer
                write_atomically(ckpt_dir / buffer_name, lambda file: dump_replay_buffer(buffer, file))
            vec_normalize = self.model.get_vec_normalize_env()
            if vec_normalize is not None:
                names["vecnormalize"] = normalize_name = f"vecnormalize_{steps}.pkl"
                write_atomically(ckpt_dir / normalize_name, lambda file: pickle.dump(vec_normalize, file))
            write_atomically(ckpt_dir / "checkpoint.json", lambda f: f.write(json.dumps(names).encode()))
            save_info(steps)
            self.last_checkpoint, self.checkpoint_due = steps, False
            for old in ckpt_dir.iterdir():  # keep only the checkpoint just written
                if old.name not in {"checkpoint.json", *map(str, names.values())}:
                    old.unlink()

    callback = RunCallback()
    try:
        if spec.timesteps > start:
            # Off-policy algorithms dump their metrics every log_interval episodes (SB3's default: 4); every episode.
            log_interval: dict[str, Any] = {"log_interval": 1} if isinstance(model, OffPolicyAlgorithm) else {}
            model.learn(spec.timesteps - start, callback=callback, reset_num_timesteps=start == 0, **log_interval)
        else:  # resumed after the last step (a crash between the final checkpoint and done)
            callback.init_callback(model)
        callback.finish()
        save_info(model.num_timesteps, done=True)
    except KeyboardInterrupt:  # Ctrl-C: the attempt is recorded as interrupted, at its last checkpoint
        if threading.current_thread() is threading.main_thread():  # a pack's seeds run in threads of their own
            signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second one must not cut this record short
        attempt["interrupted"] = True
        write_atomically(info_path, lambda file: file.write(json.dumps(info, indent=1).encode()))
        print(
            f"compare: interrupted at step {model.num_timesteps}; the run resumes from its checkpoint at step "
            f"{attempt['end_step']}",
            flush=True,
        )
        raise


def start_step(spec: RunSpec) -> int | None:
    """The step a run resumes from (its checkpoint's, 0 for a new run), or ``None`` for a finished run."""
    run_dir = Path(spec.run_dir)
    info_path, checkpoint = run_dir / "run.json", run_dir / "checkpoint" / "checkpoint.json"
    if info_path.exists() and json.loads(info_path.read_text()).get("done"):
        return None
    return int(json.loads(checkpoint.read_text())["timesteps"]) if checkpoint.exists() else 0


def why_not_packed(spec: RunSpec) -> str | None:
    """Why ``spec``'s run cannot be a seed of a pack (``None`` when it can)."""
    if spec.algo not in TDMPC_ALGOS:
        return f"{spec.algo} is not of the TD-MPC family (packing applies to {' and '.join(TDMPC_ALGOS)})"
    if float(spec.hyperparams.get("nominal_policy_prob", 0) or 0) != 0:
        return "nominal_policy_prob is not 0 (episodes collected by pi take no plan, so the seeds would not line up)"
    return None


def pack_groups(specs: list[RunSpec]) -> list[list[RunSpec]]:
    """The unfinished runs of ``specs`` in groups that can run as one pack (same start step, each packable), in
    order; a run that cannot be packed, or starts at a step no other does, is a group of its own."""
    groups: dict[Any, list[RunSpec]] = {}
    for spec in specs:
        step = start_step(spec)
        if step is None:
            continue
        key = (step, spec.timesteps) if why_not_packed(spec) is None else ("alone", spec.run_dir)
        groups.setdefault(key, []).append(spec)
    return list(groups.values())


def run_pack(specs: list[RunSpec]) -> None:
    """Train the runs of ``specs`` (one algorithm and config, seeds differing) as packs in this process: each run's
    folder, files, checkpoints and resume exactly as :func:`run`'s; runs resuming from different steps form packs
    of their own (one after another), and a run that cannot be packed (:func:`why_not_packed`) runs alone."""
    from sb3_tdmpc_pc2.lockstep import Lockstep

    for group in pack_groups(specs):
        if len(group) == 1:
            reason = why_not_packed(group[0])
            if reason is not None and len(specs) > 1:
                print(f"compare: {Path(group[0].run_dir).name} of {group[0].name} runs unpacked: {reason}", flush=True)
            run(group[0])
            continue
        names = [f"{spec.name}/{Path(spec.run_dir).name}" for spec in group]
        lockstep = Lockstep(len(group), seed=group[0].seed, names=names)
        lockstep.run([functools.partial(run, spec, lockstep, index) for index, spec in enumerate(group)])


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
        difference
        for key in RESULT_SETTINGS
        for difference in _differences(
            key, stored.get(key, SETTING_DEFAULTS_BEFORE.get(key, _UNSET)), getattr(spec, key)
        )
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


_UNSET = object()


def _differences(key: str, stored: Any, now: Any) -> list[str]:
    """``"KEY: stored X, now Y"`` for a setting that changed; for a dict (the config entry), one such line per key
    of it that changed (``hyperparams.batch_size: stored 32, now 64``), the keys that agree left out."""
    if isinstance(stored, dict) and isinstance(now, dict):
        return [
            line
            for name in sorted({*stored, *now})
            for line in _differences(f"{key}.{name}", stored.get(name, _UNSET), now.get(name, _UNSET))
        ]
    if stored == now:
        return []
    if stored is _UNSET:
        return [f"{key}: not set before, now {now!r}"]
    if now is _UNSET:
        return [f"{key}: stored {stored!r}, now not set"]
    return [f"{key}: stored {stored!r}, now {now!r}"]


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
            write_atomically(info_path, lambda file: file.write(json.dumps(info, indent=1).encode()))
