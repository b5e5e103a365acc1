"""The rl-zoo3 configs of ``compare``'s ``--algos``: an entry NAME reads ``CONF_DIR/NAME.yml``, an algorithm's
config or a variant's (a top-level ``algo:`` key, and possibly ``base:`` and ``hyperparams:``); and the ``--env``
check (a registered ID, or a suggestion) and the entry of an env's alias.
"""

from __future__ import annotations

import difflib
import importlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sb3_tdmpc_pc2.config_files import raw_entry as _raw_entry
from sb3_tdmpc_pc2.config_files import read_yaml as _read_yaml
from sb3_tdmpc_pc2.config_files import same_env_key

__all__ = ["_raw_entry", "_read_yaml", "check_env", "resolve_algos", "same_env_key"]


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


def check_env(env: str) -> None:
    """Refuse an ``--env`` that is not a registered Gymnasium ID, naming the closest registered ones.

    ``MODULE:ID`` imports MODULE first, as ``gym.make`` does.

    :raises ValueError: for an unknown ID (or a module that cannot be imported)
    """
    import gymnasium as gym

    import envs  # noqa: F401 - registers the project's IDs

    module, _, name = env.rpartition(":")
    if module:
        try:
            importlib.import_module(module)
        except ImportError as error:
            raise ValueError(f"--env {env}: cannot import {module}: {error}") from None
    try:
        gym.spec(name)
    except gym.error.Error:
        close = difflib.get_close_matches(name, list(gym.registry), n=3)
        hint = f"; did you mean {' or '.join(close)}?" if close else "."
        raise ValueError(
            f"--env {env}: no such environment ID{hint} `python -c 'import envs; print(envs.list_envs())'` lists "
            "the project's IDs (DeepMind Control and H1-hand); Gymnasium's own IDs work too."
        ) from None


def _entry(config: Path, env: str) -> dict[str, Any]:
    """The config's entry for ``env``, as plain JSON data (the settings a run is checked against)."""
    return json.loads(json.dumps(_raw_entry(config, env), default=repr))
