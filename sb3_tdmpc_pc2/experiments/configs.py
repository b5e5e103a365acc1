"""The rl-zoo3 configs of ``compare``'s ``--algos``: an entry NAME reads ``CONF_DIR/NAME.yml``, an algorithm's
config or a variant's (a top-level ``algo:`` key, and possibly ``base:`` and ``hyperparams:``).
"""

from __future__ import annotations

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
    if env not in data:
        raise ValueError(f"{config} has no entry for {env}: add one (e.g. `{env}: {{<<: *default}}`).")
    return data[env]


def _entry(config: Path, env: str) -> dict[str, Any]:
    """The config's entry for ``env``, as plain JSON data (the settings a run is checked against)."""
    return json.loads(json.dumps(_raw_entry(config, env), default=repr))
