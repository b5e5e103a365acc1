"""rl-zoo3 with ``tdmpcpc2`` and ``tdmpc2`` registered, our envs imported and our configs as defaults.

``python -m sb3_tdmpc_pc2.zoo SCRIPT [ARGS]`` runs rl-zoo3's own ``train``, ``enjoy`` or
``record_video`` script (same flags, same folder layout); only what rl-zoo3 does not know is added:

* ``ALGOS["tdmpcpc2"] = TDMPCPC2`` and ``ALGOS["tdmpc2"] = TDMPC2``;
* an Optuna sampler for both in ``HYPERPARAMS_SAMPLER`` (``train --optimize``; ``--storage
  sqlite:///study.db --study-name NAME`` lets several machines share one study); each trial stores the rest
  of the configuration it ran with (the config's fixed keys and the derived ``num_elites``, ``num_pi_trajs``)
  as user attributes, which the "Best trial" report lists beside its params; ``train --trial-id N`` trains
  with trial N's parameters, trial 0 included (rl-zoo3 alone skips trial 0);
* ``--num-threads N`` on every subcommand (rl-zoo3's ``record_video`` lacks it) is the user's choice of torch
  threads, which ``learn`` and ``predict`` keep; without it they follow the model's ``num_threads`` (``"auto"``: one
  thread for a small model, e.g. ``zoo_configs/cpu_small``'s);
* ``train`` reads ``zoo_configs/{algo}.yml`` unless ``--conf-file`` is given; a variant's config (a top-level
  ``algo:`` and ``base:``, such as ``zoo_configs/cpu_small/bc.yml``) is resolved to its entry for ``--env`` (the
  base's entry with the variant's ``hyperparams:``), which rl-zoo3 reads as a config of its own.

Examples::

    python -m sb3_tdmpc_pc2.zoo train --algo tdmpcpc2 --env h1hand-run
    python -m sb3_tdmpc_pc2.zoo enjoy --algo tdmpcpc2 --env h1hand-run -f logs/
    python -m sb3_tdmpc_pc2.zoo train --algo tdmpcpc2 --env cartpole-swingup --optimize \\
        --storage sqlite:///tdmpc.db --study-name cartpole --n-trials 20
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import io
import json
import os
import runpy
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import optuna

import envs  # noqa: F401  (registers the Gymnasium IDs)
from sb3_tdmpc_pc2.algorithm import TDMPC2, TDMPCPC2
from sb3_tdmpc_pc2.config_files import INSTALLED_CONFIGS as INSTALLED_CONFIGS  # re-exported: its old home
from sb3_tdmpc_pc2.config_files import config_dir, raw_entry, read_yaml, resolve_config_path
from sb3_tdmpc_pc2.keywords import UnknownKeywordError
from sb3_tdmpc_pc2.presets import choose_threads

if TYPE_CHECKING:
    from rl_zoo3.exp_manager import ExperimentManager

    Objective = Callable[[ExperimentManager, optuna.Trial], float]


#: The folder of our rl-zoo3 hyperparameter files (``{algo}.yml``).
CONFIG_DIR = config_dir()
#: rl-zoo3's scripts, with what each does.
SCRIPTS = {
    "train": "train an agent (hyperparameters from zoo_configs/ALGO.yml), or tune them with --optimize",
    "enjoy": "run a trained agent (headless: --no-render, the default without a display)",
    "record_video": "record a video of a trained agent",
}


def usage() -> str:
    """The help of ``python -m sb3_tdmpc_pc2.zoo``: the subcommands and how to get each one's flags."""
    lines = [
        "usage: python -m sb3_tdmpc_pc2.zoo {" + ",".join(SCRIPTS) + "} [rl-zoo3 arguments]",
        "",
        "rl-zoo3 with tdmpcpc2 and tdmpc2 registered and our environments and configs.",
        "",
        "subcommands:",
        *(f"  {name:<13} {text}" for name, text in SCRIPTS.items()),
        "",
        "python -m sb3_tdmpc_pc2.zoo SUBCOMMAND --help lists its flags, e.g. --num-threads N (torch threads).",
    ]
    return "\n".join(lines)


#: The help of ``--num-threads``, rl-zoo3's own words for train and enjoy.
NUM_THREADS_HELP = "Number of threads for PyTorch (-1 to use default)"


def pop_num_threads(args: Sequence[str]) -> tuple[list[str], int | None]:
    """``args`` without ``--num-threads N``, and N (``None`` when not given)."""
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--num-threads", type=int, default=None)
    known, rest = parser.parse_known_args(list(args))
    return rest, known.num_threads


def _has_display() -> bool:
    """Whether a window can open: always off Linux, else only with an X11 or Wayland display."""
    return not sys.platform.startswith("linux") or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def sample_tdmpc_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]
) -> dict[str, Any]:
    """Optuna search space of TD-M(PC)^2 / TD-MPC2 (rl-zoo3's sampler signature).

    Samples the learning rate, the constraint (``prior_coef``, ``scale_threshold``), the entropy
    weight, the planning horizon and MPPI population, and the batch size. Elites and policy
    trajectories scale with the population as in the paper (64 and 24 of 512). Architecture sizes
    are left to the config, so a tiny config stays tiny.
    """
    num_samples = trial.suggest_categorical("num_samples", [128, 256, 512])
    population = _population(num_samples)
    for key in ("num_elites", "num_pi_trajs"):  # derived, not sampled: a user attribute, as rl-zoo3's samplers do
        trial.set_user_attr(key, population[key])
    return {
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 1e-3, log=True),
        "prior_coef": trial.suggest_float("prior_coef", 0.1, 10.0, log=True),
        "scale_threshold": trial.suggest_float("scale_threshold", 0.5, 5.0, log=True),
        "entropy_coef": trial.suggest_float("entropy_coef", 1e-5, 1e-3, log=True),
        "horizon": trial.suggest_categorical("horizon", [3, 5]),
        "batch_size": trial.suggest_categorical("batch_size", [64, 128, 256]),
        **population,
    }


def _population(num_samples: int) -> dict[str, int]:
    return {
        "num_samples": num_samples,
        "num_elites": max(1, num_samples // 8),
        "num_pi_trajs": max(1, num_samples * 3 // 64),
    }


def convert_tdmpc_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """Turn a study's stored parameters back into constructor keywords (``train --trial-id``)."""
    params = dict(sampled_params)
    if "num_samples" in params:
        params.update(_population(int(params["num_samples"])))
    return params


def record_configuration(trial: optuna.Trial, hyperparams: dict[str, Any], **settings: Any) -> None:
    """Store on ``trial``, as user attributes, every keyword it ran with that is not one of its sampled params:
    the config's fixed values and the derived ones (``num_elites``, ``num_pi_trajs``), and ``settings``
    (``n_envs``, ``n_timesteps``). Params and user attributes together are then the whole configuration, which
    rl-zoo3's "Best trial" report prints and its report CSV holds. Values that are not JSON are stored as repr.
    """
    values = {**hyperparams, **convert_tdmpc_params(trial.params), **settings}
    for key, value in sorted(values.items()):
        if key not in trial.params:
            trial.set_user_attr(key, json.loads(json.dumps(value, default=repr)))


def _records_configuration(objective: Objective) -> Objective:
    """Wrap rl-zoo3's ``ExperimentManager.objective`` so that each trial of ours records its whole configuration
    (:func:`record_configuration`) once its params are sampled."""
    if getattr(objective, "records_configuration", False):
        return objective

    @functools.wraps(objective)
    def wrapper(manager: ExperimentManager, trial: optuna.Trial) -> float:
        try:
            return objective(manager, trial)
        finally:
            if manager.algo in ("tdmpcpc2", "tdmpc2") and trial.params:
                record_configuration(
                    trial, manager._hyperparams, n_envs=manager.n_envs, n_timesteps=manager.n_timesteps
                )

    wrapper.records_configuration = True  # type: ignore[attr-defined]  # a marker on the function object
    return wrapper


def _applies_trial_zero(
    read_hyperparameters: Callable[[ExperimentManager], tuple[dict[str, Any], dict[str, Any]]],
) -> Callable[[ExperimentManager], tuple[dict[str, Any], dict[str, Any]]]:
    """Wrap rl-zoo3's ``ExperimentManager.read_hyperparameters`` so that ``--trial-id 0`` applies that trial's
    parameters, as every other trial id does: rl-zoo3 tests the id for truth, so trial 0, often the best of a small
    study, trained with the config's values. The trial's parameters come after the config's and before
    ``--hyperparams``, in rl-zoo3's order."""
    if getattr(read_hyperparameters, "applies_trial_zero", False):
        return read_hyperparameters

    @functools.wraps(read_hyperparameters)
    def wrapper(manager: ExperimentManager) -> tuple[dict[str, Any], dict[str, Any]]:
        if not (manager.storage and manager.study_name and manager.trial_id == 0):
            return read_hyperparameters(manager)
        print(f"Loading trial 0 of the Optuna study {manager.study_name}...")
        given = manager.custom_hyperparams
        trial = manager.load_trial(manager.storage, manager.study_name, 0)
        manager.custom_hyperparams = {**trial, **(given or {})}
        try:
            return read_hyperparameters(manager)
        finally:
            manager.custom_hyperparams = given

    wrapper.applies_trial_zero = True  # type: ignore[attr-defined]  # a marker on the function object
    return wrapper


def register() -> None:
    """Register our algorithms and their Optuna sampler into rl-zoo3 (idempotent)."""
    from rl_zoo3.exp_manager import ExperimentManager
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS

    ours: dict[str, type[TDMPCPC2]] = {"tdmpcpc2": TDMPCPC2, "tdmpc2": TDMPC2}
    for name, algo in ours.items():
        ALGOS[name] = algo
        HYPERPARAMS_SAMPLER[name] = sample_tdmpc_params
        HYPERPARAMS_CONVERTER[name] = convert_tdmpc_params
    # rl-zoo3 has no hook for this: its method is replaced by the wrapped one (mypy refuses both the method
    # assignment and a plain callable in a method's place)
    ExperimentManager.objective = _records_configuration(  # type: ignore[method-assign, assignment]
        ExperimentManager.objective
    )
    ExperimentManager.read_hyperparameters = _applies_trial_zero(  # type: ignore[method-assign, assignment]
        ExperimentManager.read_hyperparameters
    )


def with_default_config(args: Sequence[str]) -> list[str]:
    """``args`` of ``train`` with ``--conf-file zoo_configs/{algo}.yml`` appended if none was given; a given relative
    path that is not there from the working directory is looked for in the installed copy too
    (:func:`~sb3_tdmpc_pc2.config_files.resolve_config_path`).

    :raises SystemExit: for a ``--conf-file`` found nowhere, naming the places looked
    """
    args = list(args)
    found = _conf_file(args)
    if found is not None:
        index, value = found
        try:
            path = str(resolve_config_path(value))
        except ValueError as error:
            raise SystemExit(f"zoo: error: {error}") from None
        args[index] = path if args[index] == value else f"--conf-file={path}"
        return args
    if any(a in ("-conf", "--conf-file") for a in args):  # the flag without a value: rl-zoo3's own error
        return args
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--algo", default="ppo")  # rl-zoo3's default
    algo = parser.parse_known_args(args)[0].algo
    config = CONFIG_DIR / f"{algo}.yml"
    if config.is_file():
        return [*args, "--conf-file", str(config)]
    if algo in ("tdmpcpc2", "tdmpc2"):  # rl-zoo3 ships no file for them
        raise SystemExit(f"No {config}: pass --conf-file, or point SB3_TDMPC_ZOO_CONFIGS at a zoo_configs folder.")
    return args


def _conf_file(args: Sequence[str]) -> tuple[int, str] | None:
    """Where ``--conf-file`` (``-conf``, ``--conf-file=``) is in ``args``: its value's token's index, and the value."""
    for i, arg in enumerate(args):
        if arg in ("-conf", "--conf-file") and i + 1 < len(args):
            return i + 1, args[i + 1]
        if arg.startswith("--conf-file="):
            return i, arg.split("=", 1)[1]
    return None


def resolve_variant(args: Sequence[str], folder: Path) -> list[str]:
    """``args`` of ``train`` with a variant's ``--conf-file`` (a file with a top-level ``base:``) replaced by a file in
    ``folder`` that holds its entry for ``--env``, resolved: the base's entry with the variant's ``hyperparams:``
    set (as ``compare --algos`` reads it; a base without that entry gives its ``default``, as rl-zoo3 does).
    rl-zoo3 looks for the env's entry in the file itself and knows no ``base:``. Other ``args`` are returned as given.

    :raises SystemExit: when ``--algo`` is not the variant's ``algo:``, or the base has no entry for the env
    """
    import yaml

    args = list(args)
    found = _conf_file(args)
    if found is None or not found[1].endswith((".yml", ".yaml")) or not Path(found[1]).is_file():
        return args
    config = Path(found[1])
    data = read_yaml(config)
    if data.get("base") is None:
        return args
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--algo", default="ppo")  # rl-zoo3's default
    parser.add_argument("--env", default="CartPole-v1")
    known = parser.parse_known_args(args)[0]
    if data.get("algo", known.algo) != known.algo:
        raise SystemExit(f"zoo: error: {config} is a variant of algo {data['algo']}: pass --algo {data['algo']}.")
    try:
        entry = raw_entry(config, known.env)
    except ValueError as missing:
        try:
            entry = raw_entry(config, "default")
        except ValueError:
            raise SystemExit(f"zoo: error: {missing}") from missing
    resolved = folder / config.name
    resolved.write_text(
        f"# {known.env} of {config}, with its base: {data['base']} resolved (python -m sb3_tdmpc_pc2.zoo)\n"
        + yaml.safe_dump({known.env: entry}, sort_keys=False)
    )
    index, _ = found
    args[index] = str(resolved) if args[index] == found[1] else f"--conf-file={resolved}"
    return args


def main(argv: Sequence[str] | None = None) -> None:
    """Run an rl-zoo3 script: ``main(["train", "--algo", "tdmpcpc2", "--env", "cartpole-swingup"])``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] in (["-h"], ["--help"]):
        print(usage())
        raise SystemExit(0)
    if not argv or argv[0] not in SCRIPTS:
        raise SystemExit(usage())
    register()
    script, args = argv[0], argv[1:]
    resolved = tempfile.TemporaryDirectory(prefix="sb3_tdmpc_zoo_")  # a variant's resolved config, for the run
    given = args  # with the config file the user named (not a variant's resolved copy), for the messages
    if script == "train":
        from rl_zoo3.train import train as run

        given = with_default_config(args)
        args = resolve_variant(given, Path(resolved.name))
    elif script == "enjoy":
        from rl_zoo3.enjoy import enjoy as run

        if "--no-render" not in args and not _has_display():
            print("No display: running without rendering (--no-render); record_video saves videos instead.")
            args = [*args, "--no-render"]
    else:  # rl-zoo3's record_video is a script without a function, and has no --num-threads: taken off here
        wants_help = any(a in ("-h", "--help") for a in args)

        def run() -> None:
            _record_video(wants_help)

    num_threads = pop_num_threads(args)[1]
    if num_threads is not None and num_threads > 0:
        choose_threads(num_threads)  # rl-zoo3 sets it too (not record_video's): as the user's, even at torch's default
    if script == "record_video":
        args = pop_num_threads(args)[0]

    saved_argv = sys.argv
    sys.argv = [f"{Path(sys.argv[0]).name} {script}", *args]
    try:
        run()
    except UnknownKeywordError as error:  # a misspelt config key: the message, not rl-zoo3's long traceback
        raise SystemExit(f"zoo: error: {error} Fix the key in {_hyperparameter_sources(given)}.") from error
    finally:
        sys.argv = saved_argv
        resolved.cleanup()


def _record_video(wants_help: bool) -> None:
    """Run rl-zoo3's ``record_video`` script on ``sys.argv`` (without ``--num-threads``, which :func:`main` took off
    and applied). Its parser is built inside ``if __name__ == "__main__"``, where nothing reaches it, so for
    ``--help`` its help is captured and the flag's line added."""
    if not wants_help:
        runpy.run_module("rl_zoo3.record_video", run_name="__main__")
        return
    text = io.StringIO()
    try:
        with contextlib.redirect_stdout(text):
            runpy.run_module("rl_zoo3.record_video", run_name="__main__")
    finally:
        print(text.getvalue().rstrip("\n"))
        print(f"  --num-threads NUM_THREADS\n                        {NUM_THREADS_HELP} (added by sb3_tdmpc_pc2.zoo)")


def _hyperparameter_sources(args: Sequence[str]) -> str:
    """Where rl-zoo3 read the hyperparameters of ``args`` from: the config file's entry, and ``--hyperparams``."""
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--env", default="?")
    parser.add_argument("-conf", "--conf-file", default=None)
    parser.add_argument("-params", "--hyperparams", nargs="+", default=None)
    known = parser.parse_known_args(list(args))[0]
    sources = [f"the {known.env} entry of {known.conf_file}"] if known.conf_file else []
    if known.hyperparams:
        sources.append("--hyperparams")
    return " or ".join(sources) or "the hyperparameters"


if __name__ == "__main__":
    main()
