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
    if env in data:
        return data[env]
    same = same_env_key(env, data)
    if same is None:
        raise ValueError(f"{config} has no entry for {env}: add one (e.g. `{env}: {{<<: *default}}`).")
    return data[same]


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


def same_env_key(env: str, data: dict[str, Any]) -> str | None:
    """The key of ``data`` that is ``env`` under another registered name (an alias: the same entry point, keyword
    arguments and episode length in Gymnasium's registry, e.g. ``h1hand-sit-simple`` and ``h1hand-sit_simple``);
    ``None`` when there is none, or ``env`` is not registered."""
    import gymnasium as gym

    import envs  # noqa: F401 - registers the project's IDs

    def identity(spec: Any) -> tuple[Any, ...]:
        return (spec.entry_point, json.dumps(spec.kwargs, sort_keys=True, default=repr), spec.max_episode_steps)

    try:
        wanted = identity(gym.spec(env.rpartition(":")[2]))
    except gym.error.Error:
        return None
    same = [
        key for key in data if isinstance(key, str) and key in gym.registry and identity(gym.registry[key]) == wanted
    ]
    return same[0] if same else None


def _entry(config: Path, env: str) -> dict[str, Any]:
    """The config's entry for ``env``, as plain JSON data (the settings a run is checked against)."""
    return json.loads(json.dumps(_raw_entry(config, env), default=repr))
