"""The reward terms HumanoidBench's locomotion tasks share (dm_control's ``rewards.tolerance`` throughout, in
the faster form of :mod:`envs.h1hand.tolerance`).

Notation of the reference (``humanoidbench_tasks.md`` §1): S = :func:`standing`, U = :func:`upright`,
C = :func:`small_control`, M(v) = :func:`move`, D = :func:`dont_move`.
"""

from __future__ import annotations

import numpy as np

from envs.h1hand.tolerance import tolerance

INF = float("inf")
STAND_HEIGHT = 1.65
STAND_MARGIN = STAND_HEIGHT / 4  # 0.4125, also where the standing height is raised (balance)


def standing(head_z: float, height: float = STAND_HEIGHT, margin: float = STAND_MARGIN) -> float:
    """S: gaussian tolerance of the head height above ``height``."""
    return tolerance(head_z, bounds=(height, INF), margin=margin)


def upright(torso_zz: float, bound: float = 0.9, margin: float = 1.9) -> float:
    """U: linear tolerance of the torso's zz rotation entry above ``bound`` (0 at ``margin`` below it)."""
    return tolerance(torso_zz, bounds=(bound, INF), sigmoid="linear", margin=margin, value_at_margin=0)


def small_control(actuator_force: np.ndarray) -> float:
    """C: ``(4 + mean over actuators of the quadratic tolerance of the force, margin 10) / 5``.

    With bounds (0, 0) and value 0 at the margin, that tolerance is ``max(0, 1 - (F / 10)^2)``.
    """
    tol = np.maximum(0.0, 1.0 - np.square(actuator_force / 10.0))
    return float((4.0 + tol.mean()) / 5.0)


def move(speed: float, target: float) -> float:
    """M(v): ``(5 * linear tolerance of the forward speed above v (margin v) + 1) / 6``."""
    tol = tolerance(speed, bounds=(target, INF), margin=target, value_at_margin=0, sigmoid="linear")
    return (5.0 * tol + 1.0) / 6.0


def dont_move(com_velocity_xy: np.ndarray) -> float:
    """D: mean gaussian tolerance of the horizontal centre-of-mass velocity around 0 (margin 2)."""
    return (tolerance(com_velocity_xy[0], margin=2) + tolerance(com_velocity_xy[1], margin=2)) / 2
