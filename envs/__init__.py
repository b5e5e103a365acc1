"""Gymnasium environments for sb3-tdmpc-pc2.

Importing this package registers every environment ID:

* the DeepMind Control tasks under the TD-MPC2 protocol (``cartpole-swingup``, ``dog-trot``, ...),
  see :mod:`envs.dmc`;
* the H1-hand humanoid locomotion suite (``h1hand-run``, ...), see :mod:`envs.h1hand`.

This package never imports :mod:`sb3_tdmpc_pc2`; the algorithm package imports it to register IDs.
"""

from __future__ import annotations

import multiprocessing.forkserver

from envs import dmc, h1hand

__all__ = ["list_envs", "register_envs"]


def register_envs() -> None:
    """Register every environment ID with Gymnasium (idempotent)."""
    dmc.register()
    h1hand.register()


def list_envs(suite: str | None = None) -> list[str]:
    """Return the registered environment IDs, optionally of one suite (``"dmc"`` or ``"h1hand"``)."""
    suites = {"dmc": dmc.env_ids, "h1hand": h1hand.env_ids}
    if suite is not None and suite not in suites:
        raise ValueError(f"Unknown suite {suite!r}; choose one of {sorted(suites)}.")
    chosen = [suite] if suite is not None else list(suites)
    return [env_id for name in chosen for env_id in suites[name]()]


def _preload_in_forkserver() -> None:
    """Have multiprocessing's fork server import this package, so that ``SubprocVecEnv`` workers know
    our IDs even when the main module does not import it (notebooks, pytest, ``python -c``).

    Workers started with ``spawn`` re-import only the main module: there, import ``envs`` (or
    ``sb3_tdmpc_pc2``) at the top of the script, or make ``"envs:<ID>"``, which imports it first.
    """
    preload = getattr(getattr(multiprocessing.forkserver, "_forkserver", None), "_preload_modules", None)
    if isinstance(preload, list) and __name__ not in preload:
        multiprocessing.forkserver.set_forkserver_preload([*preload, __name__])


register_envs()
_preload_in_forkserver()
