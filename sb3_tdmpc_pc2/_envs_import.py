"""Import our ``envs`` package, refusing another module of that name that would shadow it."""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path
from types import ModuleType

#: Where our ``envs`` package lies: beside this package, in a checkout as in site-packages.
OURS = Path(__file__).resolve().parent.parent / "envs"


def _location(module: ModuleType | None) -> Path | None:
    """The file (or package folder) that ``import envs`` loads, without importing it."""
    if module is not None:
        origin = getattr(module, "__file__", None)
    else:
        spec = importlib.util.find_spec("envs")
        if spec is None:
            return None
        origin = spec.origin if spec.has_location else None
        if origin is None and spec.submodule_search_locations:  # a namespace package
            return Path(list(spec.submodule_search_locations)[0]).resolve()
    if origin is None:
        return None
    path = Path(origin).resolve()
    return path.parent if path.name == "__init__.py" else path


def import_envs() -> ModuleType:
    """``import envs`` (which registers the Gymnasium IDs), after checking that it is ours.

    :raises ImportError: when another ``envs`` (a user's ``envs/`` folder or ``envs.py`` in the working
        directory, or an installed package of that name) comes first on ``sys.path``
    """
    if (OURS / "__init__.py").is_file():
        found = _location(sys.modules.get("envs"))
        if found != OURS:
            raise ImportError(
                f"Another module named 'envs' ({found}) shadows sb3_tdmpc_pc2's environment package ({OURS}): Python "
                "imports the first 'envs' on sys.path, and the working directory or the script's folder comes first. "
                "Rename your 'envs' folder or module, or run from another directory."
            )
    return importlib.import_module("envs")
