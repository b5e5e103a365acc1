"""DeepMind Control tasks as Gymnasium IDs under the TD-MPC2 evaluation protocol.

Every task of ``dm_control.suite`` is registered under TD-MPC2's short name (``cartpole-swingup``,
``cup-catch``, ``pointmass-easy``, ``dog-trot``, ...); see :class:`envs.dmc.env.DMCEnv` for the
protocol. Registering imports neither dm-control nor shimmy: they load with the first environment.

``python -m envs.dmc --markdown`` prints the table of IDs with their observation/action sizes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import gymnasium as gym

from envs.dmc.tasks import TASKS, resolve

if TYPE_CHECKING:
    from envs.dmc.env import DMCEnv

__all__ = ["DMCEnv", "env_dims", "env_ids", "make_dmc", "register"]

_ENTRY_POINT = "envs.dmc.env:DMCEnv"


def register() -> None:
    """Register every DMControl ID with Gymnasium (idempotent: known IDs are left alone)."""
    for env_id in TASKS:
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=_ENTRY_POINT, kwargs={"task": env_id})


def env_ids() -> list[str]:
    """The DMControl IDs this module registers, in ``dm_control.suite.ALL_TASKS`` order."""
    return list(TASKS)


def make_dmc(task: str, **kwargs: Any) -> DMCEnv:
    """Build a DMControl task without Gymnasium's registry (and its wrappers).

    :param task: A DMControl ID such as ``"cartpole-swingup"``.
    :param kwargs: Passed to :class:`~envs.dmc.env.DMCEnv` (``action_repeat``, ``episode_length``, ...).
    :raises ValueError: For an unknown task; the message lists close matches.
    """
    resolve(task)  # fail fast, before dm-control is imported
    from envs.dmc.env import DMCEnv

    return DMCEnv(task, **kwargs)


def env_dims(env_id: str) -> tuple[int, int]:
    """``(observation size, action size)`` of a DMControl ID (builds the dm-control task once)."""
    env = make_dmc(env_id)
    try:
        return env.observation_space.shape[0], env.action_space.shape[0]
    finally:
        env.close()


def __getattr__(name: str) -> Any:
    if name == "DMCEnv":  # imported lazily so that registration does not load dm-control
        from envs.dmc.env import DMCEnv

        return DMCEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
