"""The DeepMind Control suite tasks and their TD-MPC2-style Gymnasium IDs.

The task list mirrors ``dm_control.suite.ALL_TASKS`` (in the same order) so that registering the IDs
does not import dm-control; ``tests/test_envs_dmc.py`` checks that the two stay equal.

IDs follow TD-MPC2's naming: ``<domain>-<task>`` with underscores written as hyphens, lower case, and
two short domain names, ``cup`` for ``ball_in_cup`` and ``pointmass`` for ``point_mass``.
"""

from __future__ import annotations

import difflib

#: ``(domain, task)`` pairs of ``dm_control.suite.ALL_TASKS`` (dm_control 1.0.x).
SUITE_TASKS: tuple[tuple[str, str], ...] = (
    ("acrobot", "swingup"),
    ("acrobot", "swingup_sparse"),
    ("ball_in_cup", "catch"),
    ("cartpole", "balance"),
    ("cartpole", "balance_sparse"),
    ("cartpole", "swingup"),
    ("cartpole", "swingup_sparse"),
    ("cartpole", "two_poles"),
    ("cartpole", "three_poles"),
    ("cheetah", "run"),
    ("dog", "stand"),
    ("dog", "walk"),
    ("dog", "trot"),
    ("dog", "run"),
    ("dog", "fetch"),
    ("finger", "spin"),
    ("finger", "turn_easy"),
    ("finger", "turn_hard"),
    ("fish", "upright"),
    ("fish", "swim"),
    ("hopper", "stand"),
    ("hopper", "hop"),
    ("humanoid", "stand"),
    ("humanoid", "walk"),
    ("humanoid", "run"),
    ("humanoid", "run_pure_state"),
    ("humanoid_CMU", "stand"),
    ("humanoid_CMU", "walk"),
    ("humanoid_CMU", "run"),
    ("lqr", "lqr_2_1"),
    ("lqr", "lqr_6_2"),
    ("manipulator", "bring_ball"),
    ("manipulator", "bring_peg"),
    ("manipulator", "insert_ball"),
    ("manipulator", "insert_peg"),
    ("pendulum", "swingup"),
    ("point_mass", "easy"),
    ("point_mass", "hard"),
    ("quadruped", "walk"),
    ("quadruped", "run"),
    ("quadruped", "escape"),
    ("quadruped", "fetch"),
    ("reacher", "easy"),
    ("reacher", "hard"),
    ("stacker", "stack_2"),
    ("stacker", "stack_4"),
    ("swimmer", "swimmer6"),
    ("swimmer", "swimmer15"),
    ("walker", "stand"),
    ("walker", "walk"),
    ("walker", "run"),
)

#: Short domain names used by TD-MPC2 where they differ from dm-control's.
DOMAIN_ALIASES: dict[str, str] = {"ball_in_cup": "cup", "point_mass": "pointmass"}


def task_id(domain: str, task: str) -> str:
    """The Gymnasium ID of a dm-control task, e.g. ``("ball_in_cup", "catch") -> "cup-catch"``."""
    short_domain = DOMAIN_ALIASES.get(domain, domain)
    return f"{short_domain}-{task}".lower().replace("_", "-")


#: Gymnasium ID -> ``(domain, task)``, in suite order.
TASKS: dict[str, tuple[str, str]] = {task_id(domain, task): (domain, task) for domain, task in SUITE_TASKS}


def resolve(env_id: str) -> tuple[str, str]:
    """Return the ``(domain, task)`` of a DMControl ID.

    :param env_id: A registered ID such as ``"cartpole-swingup"``.
    :raises ValueError: For an unknown ID; the message lists the closest known IDs.
    """
    try:
        return TASKS[env_id]
    except KeyError:
        matches = difflib.get_close_matches(env_id, TASKS, n=5, cutoff=0.6)
        hint = f" Did you mean one of: {', '.join(matches)}?" if matches else ""
        raise ValueError(
            f"Unknown DMControl task {env_id!r}.{hint} See envs.dmc.env_ids() for all {len(TASKS)} tasks."
        ) from None
