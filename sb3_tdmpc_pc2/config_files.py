"""Our rl-zoo3 config files: where they are (the checkout's ``zoo_configs/`` or the installed copy), where a
relative path given on a command line points, and the entry of an env in one (a variant's ``base:`` resolved, an
env's alias). The published curves (``results/reference/``, ``--reference``) are installed and found the same way.

Both ``python -m sb3_tdmpc_pc2.zoo`` and the experiment commands (``compare``) read configs through this module,
so it imports neither of them.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

#: Where a (non-editable) ``pip install`` puts ``zoo_configs/``, under its prefix (setup.cfg's ``data_files``).
INSTALLED_CONFIGS = Path("share", "sb3_tdmpc_pc2", "zoo_configs")
#: Where it puts the published curves, ``results/reference/`` (``NAME/ENV.csv``), beside them.
INSTALLED_REFERENCE = Path("share", "sb3_tdmpc_pc2", "results", "reference")


def config_dir() -> Path:
    """``SB3_TDMPC_ZOO_CONFIGS`` if set, else the checkout's ``zoo_configs/`` (an editable install), else the copy
    that ``pip install`` puts under ``<prefix>/share/sb3_tdmpc_pc2/zoo_configs``."""
    if "SB3_TDMPC_ZOO_CONFIGS" in os.environ:
        return Path(os.environ["SB3_TDMPC_ZOO_CONFIGS"])
    checkout = Path(__file__).resolve().parent.parent / "zoo_configs"
    installed = Path(sys.prefix) / INSTALLED_CONFIGS
    return checkout if checkout.is_dir() or not installed.is_dir() else installed


def config_roots() -> list[Path]:
    """The folders a relative config path is also looked for in, after the working directory: the one above the
    installed ``zoo_configs/`` (``<prefix>/share/sb3_tdmpc_pc2``) and the one above :func:`config_dir` (the
    checkout, in an editable install), so that the documented ``zoo_configs/cpu_small/...`` and
    ``results/reference`` paths work anywhere."""
    roots = [(Path(sys.prefix) / INSTALLED_CONFIGS).parent, config_dir().parent]
    unique: list[Path] = []
    for root in roots:
        if root.resolve() not in [seen.resolve() for seen in unique]:
            unique.append(root)
    return unique


def resolve_config_path(path: str | Path, flag: str = "--conf-file", kind: str = "file") -> Path:
    """``path`` as given where it exists from the working directory (or is absolute); else, for a relative path,
    the first of :func:`config_roots` that holds it (``zoo_configs/cpu_small/tdmpcpc2.yml`` or
    ``results/reference`` of the installed copy when run outside the clone).

    :param flag: the command line's flag, for the message
    :param kind: ``"file"`` or ``"folder"``: what ``path`` must be
    :raises ValueError: when it is found nowhere, naming every place looked
    """
    path = Path(path)
    exists = Path.is_file if kind == "file" else Path.is_dir
    if exists(path):
        return path
    looked = [path.absolute()]
    if not path.is_absolute():
        for root in config_roots():
            candidate = root / path
            if exists(candidate):
                return candidate
            looked.append(candidate)
    raise ValueError(
        f"{flag} {path}: no such {kind}. Looked in {' and in '.join(str(place) for place in looked)}. Give a path "
        f"that exists from the working directory ({Path.cwd()}), or one relative to {config_roots()[0]} (the "
        "installed zoo_configs/ and results/reference/ lie there)."
    )


def read_yaml(path: Path) -> dict[str, Any]:
    """A config file's data (``{}`` for an empty one); its anchors and tags as rl-zoo3 reads them."""
    import yaml

    return yaml.load(path.read_text(), Loader=yaml.UnsafeLoader) or {}


def raw_entry(config: Path, env: str) -> dict[str, Any]:
    """The config's entry for ``env``; for a derived variant, the base's entry with the variant's keys set.

    :raises ValueError: for a missing base file, or a config without an entry for ``env`` (or an alias of it)
    """
    data = read_yaml(config)
    if data.get("base") is not None:
        base = config.parent / data["base"]
        if not base.is_file():
            raise ValueError(f"{config} derives from base: {data['base']}, but there is no {base}.")
        entry = dict(raw_entry(base, env))
        entry.update(data.get("hyperparams") or {})
        return entry
    if env in data:
        return data[env]
    same = same_env_key(env, data)
    if same is None:
        raise ValueError(f"{config} has no entry for {env}: add one (e.g. `{env}: {{<<: *default}}`).")
    return data[same]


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
