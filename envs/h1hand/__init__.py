"""H1-hand humanoid locomotion suite re-created from HumanoidBench's published figures.

Registers ``h1hand-<task>`` for the 14 tasks (``h1hand-run``, ``h1hand-sit_simple``, ... and hyphenated
aliases such as ``h1hand-sit-simple``). These IDs are this project's implementation (spec kwarg and env
metadata ``implementation="sb3_tdmpc_pc2"``). HumanoidBench's own package registers ``h1hand-<task>-v0``;
if it is importable it is imported first, and its IDs keep working beside ours. Without it, ``h1hand-<task>-v0``
(HumanoidBench's spelling, e.g. ``gym.make("h1hand-run-v0")``) is registered as ours too, the same env as
``h1hand-<task>``.

Gymnasium resolves an unversioned ID to the highest registered version of the same name, so with the
upstream package present the short name would silently become upstream's ``-v0``. To keep ours the
default for the short names in that case, ours is also registered as ``h1hand-<task>-v1``.
Nothing is built on import: models are compiled when an environment is made.
"""

from __future__ import annotations

import importlib.util

import gymnasium as gym
from gymnasium.envs.registration import EnvSpec

TASK_NAMES = (
    "stand",
    "walk",
    "run",
    "reach",
    "hurdle",
    "crawl",
    "maze",
    "sit_simple",
    "sit_hard",
    "balance_simple",
    "balance_hard",
    "stair",
    "slide",
    "pole",
)
IMPLEMENTATION = "sb3_tdmpc_pc2"
UPSTREAM_PACKAGE = "humanoid_bench"
_ENTRY_POINT = "envs.h1hand.env:H1HandEnv"
EPISODE_STEPS = 1000


def _upstream_available() -> bool:
    return importlib.util.find_spec(UPSTREAM_PACKAGE) is not None


def _add(env_id: str, task: str, unversioned: bool = False) -> None:
    """Register ``env_id`` as our env of ``task``; ``unversioned``: a versioned ID that Gymnasium does not count as
    a version of the short name (see :func:`register`)."""
    if env_id in gym.registry:
        return
    spec = EnvSpec(
        id=env_id,
        entry_point=_ENTRY_POINT,
        max_episode_steps=EPISODE_STEPS,
        kwargs={"task": task, "implementation": IMPLEMENTATION},
    )
    if unversioned:
        # Gymnasium resolves a short name to its highest version (with a warning, and that version's ID): the
        # -v0 alias is the same env as the short name, which stays itself.
        spec.version = None
    # Not gym.register(): it refuses an unversioned name when upstream's versioned one exists.
    gym.registry[env_id] = spec


def register() -> None:
    """Register the h1hand IDs (idempotent, cheap)."""
    upstream = _upstream_available()
    if upstream:  # let upstream register its -v0 IDs first, so both orders of import work
        importlib.import_module(UPSTREAM_PACKAGE)
    for task in TASK_NAMES:
        names = {f"h1hand-{task}", f"h1hand-{task.replace('_', '-')}"}
        if upstream:
            names.add(f"h1hand-{task}-v1")
        for env_id in sorted(names):
            _add(env_id, task)
        if not upstream:  # HumanoidBench's own spelling, which its users write: the same env as ours
            _add(f"h1hand-{task}-v0", task, unversioned=True)


def env_ids() -> list[str]:
    """The canonical h1hand IDs of this implementation (one per task, aliases left out)."""
    return [f"h1hand-{task}" for task in TASK_NAMES]
