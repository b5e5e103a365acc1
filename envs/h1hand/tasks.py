"""Rewards, terminations and resets of the 14 H1-hand tasks (formulas of HumanoidBench, ``humanoidbench.md``).

Each :class:`Task` reads the simulation through cached ids, returns its reward together with the reward's
components (they go into the step ``info``) and says when an episode terminates.
"""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np
from dm_control.utils.rewards import tolerance

from envs.h1hand import scenes

STAND_HEIGHT = 1.65
INF = float("inf")


def upright_term(upright: float, bound: float = 0.9, margin: float = 1.9) -> float:
    """Linear tolerance of the torso's zz entry above ``bound``."""
    return float(tolerance(upright, bounds=(bound, INF), sigmoid="linear", margin=margin, value_at_margin=0))


def standing_term(head_z: float, height: float = STAND_HEIGHT) -> float:
    """Gaussian tolerance of the head height above ``height`` (margin ``height / 4``)."""
    return float(tolerance(head_z, bounds=(height, INF), margin=height / 4))


def small_control_term(actuator_force: np.ndarray) -> float:
    """``(4 + mean(quadratic tolerance of the actuator forces, margin 10)) / 5``."""
    tol = tolerance(actuator_force, margin=10, value_at_margin=0, sigmoid="quadratic")
    return float((4.0 + np.mean(tol)) / 5.0)


def move_term(speed: float, target: float) -> float:
    """``(5 * linear tolerance of the speed above target (margin target) + 1) / 6``."""
    tol = tolerance(speed, bounds=(target, INF), margin=target, value_at_margin=0, sigmoid="linear")
    return float((5.0 * tol + 1.0) / 6.0)


def still_term(com_vel_xy: np.ndarray) -> float:
    """Mean gaussian tolerance of the horizontal centre-of-mass velocity around 0 (margin 2)."""
    return float(np.mean(tolerance(com_vel_xy, margin=2)))


class Task:
    """Base task: flat-ground locomotion helpers, ``root z < 0.2`` termination, no extra observation."""

    name: ClassVar[str] = ""
    success_bar: ClassVar[float | None] = None
    robot_height: ClassVar[float] = 0.0  # added to the keyframe root height on reset
    min_root_z: ClassVar[float | None] = 0.2
    contact_prefix: ClassVar[str | None] = None  # scene geoms whose robot contacts scale the reward by 0.1

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self._head = model.site("head").id
        self._imu = model.site("imu").id
        self._feet = np.array([model.site("left_foot").id, model.site("right_foot").id])
        self._torso = model.body("torso_link").id
        adr = model.sensor("pelvis_subtreelinvel").adr[0]
        self._com_vel = slice(adr, adr + 3)
        names = [model.geom(i).name for i in range(model.ngeom)]
        self._contact_geoms = np.array(
            [i for i, n in enumerate(names) if self.contact_prefix and n.startswith(self.contact_prefix)], dtype=int
        )

    # --- state helpers -------------------------------------------------------------------------------------
    def head_z(self, data: mujoco.MjData) -> float:
        return float(data.site_xpos[self._head, 2])

    def torso_upright(self, data: mujoco.MjData) -> float:
        return float(data.xmat[self._torso, 8])

    def com_velocity(self, data: mujoco.MjData) -> np.ndarray:
        return data.sensordata[self._com_vel]

    def touching(self, data: mujoco.MjData) -> bool:
        """Whether the robot touches one of the task's obstacle geoms (hurdles, poles, maze walls)."""
        if data.ncon == 0 or self._contact_geoms.size == 0:
            return False
        return bool(np.isin(data.contact.geom[: data.ncon], self._contact_geoms).any())

    def common_terms(self, data: mujoco.MjData) -> dict[str, float]:
        return {
            "standing": standing_term(self.head_z(data)),
            "upright": upright_term(self.torso_upright(data)),
            "small_control": small_control_term(data.actuator_force),
        }

    # --- task interface ------------------------------------------------------------------------------------
    def reset(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        """Place the task's objects (the robot is already reset)."""

    def observation(self, data: mujoco.MjData) -> np.ndarray:
        """Observation entries appended after ``qpos ⊕ qvel``."""
        return np.empty(0)

    def reward(self, data: mujoco.MjData) -> tuple[float, dict[str, float]]:
        raise NotImplementedError

    def terminated(self, data: mujoco.MjData) -> bool:
        return self.min_root_z is not None and bool(data.qpos[2] < self.min_root_z)


class Stand(Task):
    name, success_bar = "stand", 800.0

    def reward(self, data: mujoco.MjData) -> tuple[float, dict[str, float]]:
        terms = self.common_terms(data)
        terms["still"] = still_term(self.com_velocity(data)[:2])
        return float(np.prod(list(terms.values()))), terms


class Walk(Task):
    name, success_bar = "walk", 700.0
    move_speed: ClassVar[float] = 1.0
    upright_bound: ClassVar[float] = 0.9

    def reward(self, data: mujoco.MjData) -> tuple[float, dict[str, float]]:
        terms = self.common_terms(data)
        terms["upright"] = upright_term(self.torso_upright(data), self.upright_bound)
        terms["move"] = move_term(float(self.com_velocity(data)[0]), self.move_speed)
        reward = float(np.prod(list(terms.values())))
        if self.contact_prefix is not None:
            terms["collision"] = float(self.touching(data))
            reward *= 0.1 if terms["collision"] else 1.0
        return reward, terms


class Run(Walk):
    name, success_bar, move_speed = "run", 700.0, 5.0


class Hurdle(Run):
    name, success_bar, upright_bound, contact_prefix = "hurdle", None, 0.8, "hurdle_"


class Crawl(Task):
    name, success_bar, min_root_z = "crawl", None, None
    crawl_quat = np.array([0.75, 0.0, 0.65, 0.0])

    def reward(self, data: mujoco.MjData) -> tuple[float, dict[str, float]]:
        imu = data.site_xpos[self._imu]
        terms = {
            "small_control": small_control_term(data.actuator_force),
            "low_head": float(min(tolerance(imu[2], bounds=(0.6, 1.0), margin=1),
                                  tolerance(self.head_z(data), bounds=(0.6, 1.0), margin=1))),
            "move": move_term(float(self.com_velocity(data)[0]), 1.0),
            "crawl_posture": float(tolerance(np.linalg.norm(data.qpos[3:7] - self.crawl_quat), margin=1)),
            "in_tunnel": float(tolerance(imu[1], bounds=(-1.0, 1.0), margin=0)),
        }
        reward = (0.1 * terms["small_control"] + 0.25 * terms["low_head"] + 0.4 * terms["move"]
                  + 0.25 * terms["crawl_posture"]) * terms["in_tunnel"]
        return float(reward), terms


class Stair(Task):
    name, min_root_z = "stair", None

    def reward(self, data: mujoco.MjData) -> tuple[float, dict[str, float]]:
        head_z = self.head_z(data)
        feet_z = data.site_xpos[self._feet, 2]
        terms = {
            "small_control": small_control_term(data.actuator_force),
            "move": move_term(float(self.com_velocity(data)[0]), 1.0),
            "upright": upright_term(self.torso_upright(data), 0.5),
            "head_above_feet": float(np.prod(tolerance(head_z - feet_z, bounds=(1.2, INF), margin=0.45))),
        }
        return float(np.prod(list(terms.values()))), terms

    def terminated(self, data: mujoco.MjData) -> bool:
        return self.torso_upright(data) < 0.1


class Slide(Stair):
    name = "slide"


class Pole(Task):
    name, success_bar, contact_prefix = "pole", 700.0, "pole_"

    def reward(self, data: mujoco.MjData) -> tuple[float, dict[str, float]]:
        terms = self.common_terms(data)
        terms["move"] = move_term(float(self.com_velocity(data)[0]), 0.5)
        terms["collision"] = float(self.touching(data))
        reward = 0.5 * terms["small_control"] * terms["standing"] * terms["upright"] + 0.5 * terms["move"]
        return float(reward * (0.1 if terms["collision"] else 1.0)), terms


class Maze(Task):
    """Follow the corridor through the checkpoints; ``checkpoint_bonus`` on reaching each one."""

    name, success_bar, contact_prefix = "maze", 1200.0, "maze_wall_"
    checkpoints = np.array(scenes.MAZE_CHECKPOINTS)
    checkpoint_radius: ClassVar[float] = 0.5
    checkpoint_bonus: ClassVar[float] = 100.0
    move_speed: ClassVar[float] = 2.0

    def __init__(self, model: mujoco.MjModel) -> None:
        super().__init__(model)
        self.checkpoint = 0  # index of the checkpoint being approached

    def reset(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        self.checkpoint = 0

    def reward(self, data: mujoco.MjData) -> tuple[float, dict[str, float]]:
        terms = self.common_terms(data)
        offset = self.checkpoints[self.checkpoint] - data.qpos[:2]
        dist = float(np.linalg.norm(offset))
        direction = offset / max(dist, 1e-6)
        terms["move"] = move_term(float(self.com_velocity(data)[:2] @ direction), self.move_speed)
        terms["checkpoint_proximity"] = float(tolerance(dist, margin=1))
        terms["collision"] = float(self.touching(data))
        reward = (0.2 * terms["standing"] * terms["upright"] * terms["small_control"] + 0.4 * terms["move"]
                  + 0.4 * terms["checkpoint_proximity"])
        reward *= 0.1 if terms["collision"] else 1.0
        terms["checkpoint_bonus"] = 0.0
        if dist < self.checkpoint_radius and self.checkpoint < len(self.checkpoints) - 1:
            self.checkpoint += 1
            terms["checkpoint_bonus"] = self.checkpoint_bonus
        terms["checkpoint"] = float(self.checkpoint)
        return float(reward + terms["checkpoint_bonus"]), terms


class SitSimple(Task):
    name, success_bar, min_root_z = "sit_simple", 750.0, 0.5

    def __init__(self, model: mujoco.MjModel) -> None:
        super().__init__(model)
        self._seat = model.geom("chair_seat").id

    def reward(self, data: mujoco.MjData) -> tuple[float, dict[str, float]]:
        seat = data.geom_xpos[self._seat]
        imu = data.site_xpos[self._imu]
        on_chair = tolerance(data.qpos[:2] - seat[:2], bounds=(-0.19, 0.19), margin=0.2)
        terms = {
            "small_control": small_control_term(data.actuator_force),
            "sitting": float(tolerance(data.qpos[2], bounds=(0.68, 0.72), margin=0.2)),
            "on_chair": float(np.prod(on_chair)),
            "upright": upright_term(self.torso_upright(data), 0.95, margin=0.9),
            "posture": float(tolerance(self.head_z(data) - imu[2], bounds=(0.35, 0.45), margin=0.3)),
            "still": still_term(self.com_velocity(data)[:2]),
        }
        reward = (terms["small_control"] * (0.5 * terms["sitting"] + 0.5 * terms["on_chair"]) * terms["upright"]
                  * terms["posture"] * terms["still"])
        return float(reward), terms


class SitHard(SitSimple):
    """The chair is a free body placed at a random offset and yaw on reset."""

    name = "sit_hard"

    def __init__(self, model: mujoco.MjModel) -> None:
        super().__init__(model)
        self._chair_qpos = model.jnt_qposadr[model.joint("chair_free").id]

    def reset(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        adr = self._chair_qpos
        yaw = rng.uniform(-0.35, 0.35)
        data.qpos[adr:adr + 3] = [scenes.CHAIR_POS[0] + rng.uniform(-0.1, 0.05), rng.uniform(-0.1, 0.1), 0.0]
        data.qpos[adr + 3:adr + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]


class BalanceSimple(Task):
    """Stand on a free board balanced on a sphere; ends if the robot drops or the board leaves the sphere."""

    name, min_root_z = "balance_simple", 0.8
    robot_height = scenes.BALANCE_BOARD_TOP

    def __init__(self, model: mujoco.MjModel) -> None:
        super().__init__(model)
        self._board = model.body("board").id
        self._sphere = model.geom("sphere").id

    def reward(self, data: mujoco.MjData) -> tuple[float, dict[str, float]]:
        terms = self.common_terms(data)
        terms["standing"] = standing_term(self.head_z(data), STAND_HEIGHT + scenes.BALANCE_BOARD_TOP)
        terms["still"] = still_term(self.com_velocity(data)[:2])
        return float(np.prod(list(terms.values()))), terms

    def terminated(self, data: mujoco.MjData) -> bool:
        board, sphere = data.xpos[self._board], data.geom_xpos[self._sphere]
        off_sphere = np.linalg.norm(board[:2] - sphere[:2]) > scenes.BOARD_HALF[0] or board[2] < sphere[2]
        return bool(off_sphere) or super().terminated(data)


class BalanceHard(BalanceSimple):
    """As :class:`BalanceSimple`, but the sphere is free and starts rolling in a random direction."""

    name = "balance_hard"

    def __init__(self, model: mujoco.MjModel) -> None:
        super().__init__(model)
        self._sphere_dof = model.jnt_dofadr[model.joint("sphere_free").id]

    def reset(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        speed, heading = rng.uniform(0.1, 0.3), rng.uniform(0, 2 * np.pi)
        velocity = speed * np.array([np.cos(heading), np.sin(heading)])
        adr = self._sphere_dof
        data.qvel[adr:adr + 2] = velocity
        data.qvel[adr + 3:adr + 5] = [-velocity[1] / scenes.SPHERE_RADIUS, velocity[0] / scenes.SPHERE_RADIUS]


class Reach(Task):
    """Reach a random target with the left hand (our reward: healthy standing plus hand proximity)."""

    name, min_root_z = "reach", None

    def __init__(self, model: mujoco.MjModel) -> None:
        super().__init__(model)
        self._hand = model.site("left_hand").id
        self._mocap = model.body_mocapid[model.body("target").id]

    def reset(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        data.mocap_pos[self._mocap] = rng.uniform(scenes.REACH_TARGET_LOW, scenes.REACH_TARGET_HIGH)

    def observation(self, data: mujoco.MjData) -> np.ndarray:
        return np.concatenate([data.site_xpos[self._hand], data.mocap_pos[self._mocap]])

    def reward(self, data: mujoco.MjData) -> tuple[float, dict[str, float]]:
        terms = self.common_terms(data)
        dist = float(np.linalg.norm(data.site_xpos[self._hand] - data.mocap_pos[self._mocap]))
        terms["proximity"] = float(tolerance(dist, bounds=(0.0, 0.05), margin=1.0))
        terms["reached"] = float(dist < 0.05)
        healthy = terms["standing"] * terms["upright"] * terms["small_control"]
        return float(healthy * (1.0 + 4.0 * terms["proximity"]) + 10.0 * terms["reached"]), terms


TASKS: dict[str, type[Task]] = {
    cls.name: cls
    for cls in (Stand, Walk, Run, Reach, Hurdle, Crawl, Maze, SitSimple, SitHard, BalanceSimple, BalanceHard,
                Stair, Slide, Pole)
}
