"""Rewards, terminations, task resets and success bars of the 14 H1-hand tasks, as HumanoidBench defines them.

Each :class:`Task` reads the simulation through cached ids and returns its reward together with the reward's
components under upstream's info keys. Like upstream, rewards are read from ``data`` right after the physics
steps: ``qpos``/``qvel`` are the final state, positions, sensors, forces and contacts those of the last
substep's forward pass. Formulas and constants: ``humanoidbench_tasks.md`` §4 (symbols S, U, C, M, D of
:mod:`envs.h1hand.rewards`).
"""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from envs.h1hand import rewards
from envs.h1hand.rewards import INF, STAND_HEIGHT
from envs.h1hand.robot import ROBOT_NV
from envs.h1hand.tolerance import tolerance

FLOOR = "floor"
Info = dict[str, float]


class Task:
    """Base task: upright-locomotion readouts, ``root z < min_root_z`` termination, no extra observation."""

    name: ClassVar[str] = ""
    success_bar: ClassVar[float] = INF  # episode return that counts as solving the task
    min_root_z: ClassVar[float | None] = 0.2

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self._head = model.site("head").id
        self._imu = model.site("imu").id
        self._feet = np.array([model.site("left_foot").id, model.site("right_foot").id])
        self._pelvis = model.body("pelvis").id
        self._torso = model.body("torso_link").id
        self._floor = model.geom(FLOOR).id
        adr = model.sensor("pelvis_subtreelinvel").adr[0]
        self._com_vel = slice(adr, adr + 3)

    # --- readouts ------------------------------------------------------------------------------------------
    def head_z(self, data: mujoco.MjData) -> float:
        return float(data.site_xpos[self._head, 2])

    def torso_zz(self, data: mujoco.MjData) -> float:
        """zz entry of the torso's rotation matrix (1 when upright)."""
        return float(data.xmat[self._torso, 8])

    def imu(self, data: mujoco.MjData) -> np.ndarray:
        return data.site_xpos[self._imu]

    def com_velocity(self, data: mujoco.MjData) -> np.ndarray:
        """Linear velocity of the robot's centre of mass (sensor ``pelvis_subtreelinvel``)."""
        return data.sensordata[self._com_vel]

    def geom_mask(self, names: list[str]) -> np.ndarray:
        """A boolean mask over the model's geoms, true for ``names``."""
        mask = np.zeros(self.model.ngeom, dtype=bool)
        mask[[self.model.geom(name).id for name in names]] = True
        return mask

    @staticmethod
    def contact_geoms(data: mujoco.MjData) -> np.ndarray:
        """The ``(ncon, 2)`` geom ids of the active contacts."""
        return data.contact.geom[: data.ncon]

    def touches(self, data: mujoco.MjData, mask: np.ndarray) -> bool:
        """Whether an active contact has a geom of ``mask`` as a member."""
        return data.ncon > 0 and bool(mask[self.contact_geoms(data)].any())

    # --- task interface ------------------------------------------------------------------------------------
    def reset(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        """The task's own reset, after the common one (keyframe plus noise); draws come from ``rng``."""

    def observation(self, data: mujoco.MjData) -> np.ndarray:
        """Observation entries appended after ``qpos ⊕ qvel``."""
        return np.empty(0)

    def reward(self, data: mujoco.MjData) -> tuple[float, Info]:
        raise NotImplementedError

    def terminated(self, data: mujoco.MjData) -> bool:
        return self.min_root_z is not None and bool(data.qpos[2] < self.min_root_z)


class Stand(Task):
    """r = C · S · U · D."""

    name, success_bar = "stand", 800.0
    stand_height: ClassVar[float] = STAND_HEIGHT

    def reward(self, data: mujoco.MjData) -> tuple[float, Info]:
        standing = rewards.standing(self.head_z(data), self.stand_height)
        upright = rewards.upright(self.torso_zz(data))
        small_control = rewards.small_control(data.actuator_force)
        dont_move = rewards.dont_move(self.com_velocity(data)[:2])
        info = {
            "small_control": small_control,
            "stand_reward": standing * upright,
            "dont_move": dont_move,
            "standing": standing,
            "upright": upright,
        }
        return small_control * standing * upright * dont_move, info


class Walk(Task):
    """r = C · S · U(upright_bound) · M(move_speed)."""

    name, success_bar = "walk", 700.0
    move_speed: ClassVar[float] = 1.0
    upright_bound: ClassVar[float] = 0.9

    def locomotion_terms(self, data: mujoco.MjData) -> Info:
        standing = rewards.standing(self.head_z(data))
        upright = rewards.upright(self.torso_zz(data), self.upright_bound)
        return {
            "stand_reward": standing * upright,
            "small_control": rewards.small_control(data.actuator_force),
            "move": rewards.move(float(self.com_velocity(data)[0]), self.move_speed),
            "standing": standing,
            "upright": upright,
        }

    def reward(self, data: mujoco.MjData) -> tuple[float, Info]:
        info = self.locomotion_terms(data)
        return info["small_control"] * info["stand_reward"] * info["move"], info


class Run(Walk):
    name, move_speed = "run", 5.0


class Hurdle(Run):
    """Run's reward (upright bound 0.8) × 0.1 while touching a barrier wall (hurdle contacts do not count)."""

    name, upright_bound = "hurdle", 0.8
    barriers: ClassVar[tuple[str, ...]] = (
        "left_barrier_collision",
        "right_barrier_collision",
        "behind_barrier_collision",
    )

    def __init__(self, model: mujoco.MjModel) -> None:
        super().__init__(model)
        self._barriers = self.geom_mask(list(self.barriers))

    def reward(self, data: mujoco.MjData) -> tuple[float, Info]:
        reward, info = super().reward(data)
        info["wall_collision_discount"] = 0.1 if self.touches(data, self._barriers) else 1.0
        return reward * info["wall_collision_discount"], info


class Reach(Task):
    """Bring the left hand to a goal: r = 5·zz_pelvis − 1e-4·Σ qvel² + 5·[d < 1] + 10·[d < 0.05]."""

    name, success_bar, min_root_z = "reach", 12000.0, None
    goal_low: ClassVar[tuple[float, float, float]] = (-2.0, -2.0, 0.2)
    goal_high: ClassVar[tuple[float, float, float]] = (2.0, 2.0, 2.0)

    def __init__(self, model: mujoco.MjModel) -> None:
        super().__init__(model)
        self._hand = model.site("left_hand").id
        self._marker = model.body_mocapid[model.body("goal_marker").id]
        self.goal = np.zeros(3)

    def set_goal(self, data: mujoco.MjData, goal: np.ndarray) -> None:
        """Set the goal (task state; the marker only draws it)."""
        self.goal = np.array(goal, dtype=float).reshape(3)
        data.mocap_pos[self._marker] = self.goal

    def reset(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        self.set_goal(data, rng.uniform(self.goal_low, self.goal_high, size=3))

    def observation(self, data: mujoco.MjData) -> np.ndarray:
        return np.concatenate([data.site_xpos[self._hand], self.goal])

    def reward(self, data: mujoco.MjData) -> tuple[float, Info]:
        distance = float(np.linalg.norm(data.site_xpos[self._hand] - self.goal))
        healthy = 5.0 * float(data.xmat[self._pelvis, 8])
        motion = float(np.sum(data.qvel[:ROBOT_NV] ** 2))
        close = 5.0 if distance < 1.0 else 0.0
        success = 10.0 if distance < 0.05 else 0.0
        info = {
            "hand_dist": distance,
            "healthy_reward": healthy,
            "motion_penalty": motion,
            "reward_close": close,
            "reward_success": success,
        }
        return healthy - 1e-4 * motion + close + success, info


class Crawl(Task):
    """Crawl through the tunnel: (0.1·C + 0.25·min(c_imu, c_head) + 0.4·M(1) + 0.25·Q) · [−1 ≤ imu_y ≤ 1]."""

    name, success_bar, min_root_z = "crawl", 700.0, None
    crawl_quat: ClassVar[np.ndarray] = np.array([0.75, 0.0, 0.65, 0.0])  # pelvis pitched forward

    def reward(self, data: mujoco.MjData) -> tuple[float, Info]:
        imu = self.imu(data)
        crawling = tolerance(imu[2], bounds=(0.6, 1.0), margin=1)
        crawling_head = tolerance(self.head_z(data), bounds=(0.6, 1.0), margin=1)
        posture = tolerance(np.linalg.norm(data.xquat[self._pelvis] - self.crawl_quat), margin=1)
        in_tunnel = tolerance(imu[1], bounds=(-1.0, 1.0), margin=0)
        info = {
            "crawling": crawling,
            "crawling_head": crawling_head,
            "small_control": rewards.small_control(data.actuator_force),
            "move": rewards.move(float(self.com_velocity(data)[0]), 1.0),
            "in_tunnel": in_tunnel,
        }
        reward = (
            0.1 * info["small_control"] + 0.25 * min(crawling, crawling_head) + 0.4 * info["move"] + 0.25 * posture
        ) * in_tunnel
        return reward, info


class Maze(Task):
    """Walk through the maze's checkpoints, collecting 100 × stage on reaching each; × 0.1 on wall contact.

    The stage advances when the pelvis is within ``checkpoint_radius`` of the current checkpoint; the first
    checkpoint is the start, so the first reward after a reset already pays 100 (then 200, 300, 400).
    """

    name, success_bar = "maze", 1200.0
    checkpoints: ClassVar[np.ndarray] = np.array([(0.0, 0.0), (3.0, 0.0), (3.0, 6.0), (6.0, 6.0), (6.0, 6.0)])
    # Direction to walk in after reaching the checkpoint of each stage (the last stage keeps its direction).
    directions: ClassVar[np.ndarray] = np.array([(1.0, 0.0), (0.0, 1.0), (1.0, 0.0), (0.0, 1.0)])
    final_stage: ClassVar[int] = 4
    checkpoint_radius: ClassVar[float] = 0.4
    stage_bonus: ClassVar[float] = 100.0
    move_speed: ClassVar[float] = 2.0

    def __init__(self, model: mujoco.MjModel) -> None:
        super().__init__(model)
        maze = model.body("maze").id
        self._blocks = model.geom_bodyid == maze
        self.stage, self.direction = 0, self.directions[0]

    def reset_state(self) -> None:
        """Back to stage 0, walking along +x."""
        self.stage, self.direction = 0, self.directions[0]

    def reset(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        self.reset_state()

    def reward(self, data: mujoco.MjData) -> tuple[float, Info]:
        discount = 0.1 if self.touches(data, self._blocks) else 1.0
        bonus = 0.0
        if np.linalg.norm(data.xpos[self._pelvis, :2] - self.checkpoints[self.stage]) < self.checkpoint_radius:
            if self.stage < self.final_stage:
                self.direction = self.directions[self.stage]
                self.stage += 1
                bonus = self.stage_bonus * self.stage
        if self.stage == self.final_stage:
            heading = 1.0
        else:
            offset = self.com_velocity(data)[:2] - self.move_speed * self.direction
            heading = tolerance(offset[0], margin=1, sigmoid="linear", value_at_margin=0) * tolerance(
                offset[1], margin=1, sigmoid="linear", value_at_margin=0
            )
        move = (5.0 * heading + 1.0) / 6.0
        proximity = tolerance(np.linalg.norm(self.checkpoints[self.stage] - self.imu(data)[:2]), margin=1)
        standing = rewards.standing(self.head_z(data))
        upright = rewards.upright(self.torso_zz(data))
        small_control = rewards.small_control(data.actuator_force)
        info = {
            "stand_reward": standing * upright,
            "small_control": small_control,
            "move": move,
            "wall_collision_discount": discount,
            "stage_convert_reward": bonus,
            "checkpoint_proximity_reward": proximity,
            "success_subtasks": float(self.stage),
        }
        reward = (0.2 * standing * upright * small_control + 0.4 * move + 0.4 * proximity) * discount + bonus
        return reward, info


class SitSimple(Task):
    """Sit on the chair: C · (0.5·sitting + 0.5·on_chair) · U(0.95, 0.9) · posture · D, relative to the chair
    body's current position (world-frame offsets; the chair's yaw is not used)."""

    name, success_bar, min_root_z = "sit_simple", 750.0, 0.5

    def __init__(self, model: mujoco.MjModel) -> None:
        super().__init__(model)
        self._chair = model.body("chair").id

    def reward(self, data: mujoco.MjData) -> tuple[float, Info]:
        chair = data.xpos[self._chair]
        sitting = tolerance(data.qpos[2], bounds=(0.68, 0.72), margin=0.2)
        on_chair = tolerance(data.qpos[0] - chair[0], bounds=(-0.19, 0.19), margin=0.2) * tolerance(
            data.qpos[1] - chair[1], margin=0.1
        )
        posture = tolerance(self.head_z(data) - self.imu(data)[2], bounds=(0.35, 0.45), margin=0.3)
        upright = rewards.upright(self.torso_zz(data), 0.95, margin=0.9)
        small_control = rewards.small_control(data.actuator_force)
        dont_move = rewards.dont_move(self.com_velocity(data)[:2])
        sit_reward = (0.5 * sitting + 0.5 * on_chair) * upright * posture
        info = {
            "small_control": small_control,
            "sit_reward": sit_reward,
            "dont_move": dont_move,
            "sitting": sitting,
            "upright": upright,
            "sitting_posture": posture,
        }
        return small_control * sit_reward * dont_move, info


class SitHard(SitSimple):
    """sit_simple with a free chair; the robot starts at a random place and heading in front of it."""

    name = "sit_hard"
    start_x: ClassVar[tuple[float, float]] = (0.2, 0.4)
    start_y: ClassVar[tuple[float, float]] = (-0.15, 0.15)
    start_yaw: ClassVar[tuple[float, float]] = (-1.8, 1.8)

    def reset(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        data.qpos[0] = rng.uniform(*self.start_x)
        data.qpos[1] = rng.uniform(*self.start_y)
        yaw = rng.uniform(*self.start_yaw)
        data.qpos[3:7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))


class BalanceSimple(Stand):
    """Stand on a board resting on a sphere (head bound raised by 0.37, margin kept).

    Ends when the root drops below 0.8 m, or on a contact where (a) the sphere touches something other than
    the floor and the board, or (b) the floor touches something other than the sphere.
    """

    name, success_bar, min_root_z = "balance_simple", 800.0, 0.8
    stand_height = STAND_HEIGHT + 0.37

    def __init__(self, model: mujoco.MjModel) -> None:
        super().__init__(model)
        self._sphere = model.geom("pivot_sphere_collision").id
        self._board = model.geom("stand_board_collision").id

    def terminated(self, data: mujoco.MjData) -> bool:
        if super().terminated(data):
            return True
        if data.ncon == 0:
            return False
        pairs = self.contact_geoms(data)
        sphere = (pairs == self._sphere).any(axis=1)
        floor = (pairs == self._floor).any(axis=1)
        board = (pairs == self._board).any(axis=1)
        return bool((sphere & ~floor & ~board).any() or (floor & ~sphere).any())


class BalanceHard(BalanceSimple):
    """balance_simple with a free sphere rolling on the floor."""

    name = "balance_hard"


class Stair(Task):
    """r = Hl · Hr · U(0.5) · C · M(1), H = head height above each foot (≥ 1.2 m); ends when the torso tips
    past zz < 0.1."""

    name, success_bar, min_root_z = "stair", 700.0, None

    def reward(self, data: mujoco.MjData) -> tuple[float, Info]:
        feet_z = data.site_xpos[self._feet, 2]
        head_z = self.head_z(data)
        standing = tolerance(head_z - feet_z[0], bounds=(1.2, INF), margin=0.45) * tolerance(
            head_z - feet_z[1], bounds=(1.2, INF), margin=0.45
        )
        upright = rewards.upright(self.torso_zz(data), 0.5)
        small_control = rewards.small_control(data.actuator_force)
        move = rewards.move(float(self.com_velocity(data)[0]), 1.0)
        info = {
            "stand_reward": standing * upright,
            "small_control": small_control,
            "move": move,
            "standing": standing,
            "upright": upright,
        }
        return standing * upright * small_control * move, info

    def terminated(self, data: mujoco.MjData) -> bool:
        return self.torso_zz(data) < 0.1


class Slide(Stair):
    name = "slide"


class Pole(Walk):
    """(0.5·C·S·U + 0.5·M(0.5)) × 0.1 while touching a pole (a ``pole_r*`` geom; barrier contacts do not count)."""

    name, success_bar, min_root_z, move_speed = "pole", 700.0, 0.5, 0.5

    def __init__(self, model: mujoco.MjModel) -> None:
        super().__init__(model)
        self._poles = np.array(["pole_r" in model.geom(i).name for i in range(model.ngeom)])

    def reward(self, data: mujoco.MjData) -> tuple[float, Info]:
        info = self.locomotion_terms(data)
        touching = False
        if data.ncon > 0:
            pairs = self.contact_geoms(data)
            touching = bool((self._poles[pairs].any(axis=1) & (pairs != self._floor).all(axis=1)).any())
        info["collision_discount"] = 0.1 if touching else 1.0
        reward = 0.5 * info["small_control"] * info["stand_reward"] + 0.5 * info["move"]
        return reward * info["collision_discount"], info


TASKS: dict[str, type[Task]] = {
    cls.name: cls
    for cls in (
        Stand,
        Walk,
        Run,
        Reach,
        Hurdle,
        Crawl,
        Maze,
        SitSimple,
        SitHard,
        BalanceSimple,
        BalanceHard,
        Stair,
        Slide,
        Pole,
    )
}
