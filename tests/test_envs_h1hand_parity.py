"""Parity of the H1-hand suite with HumanoidBench on identical states, and each task's special rules.

Upstream's reward values on the reference's two fixed states (``humanoidbench_tasks.md`` §5) are copied below
as numbers, so these tests run from a clone, without upstream and without the reference files.
State A: the task's keyframe (no noise), zero velocity and ctrl. State B: the keyframe moved (x + 0.05,
z − 0.03, pitched 0.2 rad), qvel[0:6] = (0.4, −0.2, 0.05, 0.1, −0.2, 0.05), every other robot qvel 0.1, every
actuator commanded a quarter of its half-range above mid. Maze starts at stage 0, reach's goal is
(0.5, 0.3, 1.0), sit_hard's robot is not re-placed.
"""

from __future__ import annotations

import math

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import envs  # noqa: F401  (registers the IDs)
from envs.h1hand import collision, scenes, tasks
from envs.h1hand.env import H1HandEnv
from envs.h1hand.robot import figures

UPSTREAM_FIXED_STATES = {
    ("stand", "A"): (
        0.980327869,
        {"small_control": 0.980327869, "stand_reward": 1.0, "dont_move": 1.0, "standing": 1.0, "upright": 1.0},
    ),
    ("stand", "B"): (
        0.879471115,
        {
            "small_control": 0.930519563,
            "stand_reward": 0.997368789,
            "dont_move": 0.947633268,
            "standing": 0.997368789,
            "upright": 1.0,
        },
    ),
    ("walk", "A"): (
        0.163387978,
        {"stand_reward": 1.0, "small_control": 0.980327869, "move": 0.166666667, "standing": 1.0, "upright": 1.0},
    ),
    ("walk", "B"): (
        0.460808513,
        {
            "stand_reward": 0.997368789,
            "small_control": 0.930519563,
            "move": 0.496522819,
            "standing": 0.997368789,
            "upright": 1.0,
        },
    ),
    ("run", "A"): (
        0.163387978,
        {"stand_reward": 1.0, "small_control": 0.980327869, "move": 0.166666667, "standing": 1.0, "upright": 1.0},
    ),
    ("run", "B"): (
        0.215904525,
        {
            "stand_reward": 0.997368789,
            "small_control": 0.930519563,
            "move": 0.232637897,
            "standing": 0.997368789,
            "upright": 1.0,
        },
    ),
    ("reach", "A"): (
        10.0,
        {
            "hand_dist": 0.20678257,
            "healthy_reward": 5.0,
            "motion_penalty": 0.0,
            "reward_close": 5.0,
            "reward_success": 0.0,
        },
    ),
    ("reach", "B"): (
        9.900238389,
        {
            "hand_dist": 0.140533423,
            "healthy_reward": 4.900332889,
            "motion_penalty": 0.945,
            "reward_close": 5.0,
            "reward_success": 0.0,
        },
    ),
    ("hurdle", "A"): (
        0.163387978,
        {
            "stand_reward": 1.0,
            "small_control": 0.980327869,
            "move": 0.166666667,
            "standing": 1.0,
            "upright": 1.0,
            "wall_collision_discount": 1.0,
        },
    ),
    ("hurdle", "B"): (
        0.215904525,
        {
            "stand_reward": 0.997368789,
            "small_control": 0.930519563,
            "move": 0.232637897,
            "standing": 0.997368789,
            "upright": 1.0,
            "wall_collision_discount": 1.0,
        },
    ),
    ("crawl", "A"): (
        0.332741126,
        {
            "crawling": 0.858346907,
            "crawling_head": 0.344825997,
            "small_control": 0.980327869,
            "move": 0.166666667,
            "in_tunnel": 1.0,
        },
    ),
    ("crawl", "B"): (
        0.498599438,
        {
            "crawling": 0.884500539,
            "crawling_head": 0.393953277,
            "small_control": 0.930519563,
            "move": 0.496522819,
            "in_tunnel": 1.0,
        },
    ),
    ("maze", "A"): (
        100.262732241,
        {
            "stand_reward": 1.0,
            "small_control": 0.980327869,
            "move": 0.166666667,
            "wall_collision_discount": 1.0,
            "stage_convert_reward": 100.0,
            "checkpoint_proximity_reward": 1e-09,
            "success_subtasks": 1.0,
        },
    ),
    ("maze", "B"): (
        100.252280902,
        {
            "stand_reward": 0.997368789,
            "small_control": 0.930519563,
            "move": 0.166666667,
            "wall_collision_discount": 1.0,
            "stage_convert_reward": 100.0,
            "checkpoint_proximity_reward": 2e-09,
            "success_subtasks": 1.0,
        },
    ),
    ("sit_simple", "A"): (
        0.408428067,
        {
            "small_control": 0.980327869,
            "sit_reward": 0.416623948,
            "dont_move": 1.0,
            "sitting": 0.020417379,
            "upright": 1.0,
            "sitting_posture": 1.0,
        },
    ),
    ("sit_simple", "B"): (
        0.240684376,
        {
            "small_control": 0.930519563,
            "sit_reward": 0.272949368,
            "dont_move": 0.947633268,
            "sitting": 0.047588279,
            "upright": 1.0,
            "sitting_posture": 1.0,
        },
    ),
    ("sit_hard", "A"): (
        0.408428067,
        {
            "small_control": 0.980327869,
            "sit_reward": 0.416623948,
            "dont_move": 1.0,
            "sitting": 0.020417379,
            "upright": 1.0,
            "sitting_posture": 1.0,
        },
    ),
    ("sit_hard", "B"): (
        0.240684376,
        {
            "small_control": 0.930519563,
            "sit_reward": 0.272949368,
            "dont_move": 0.947633268,
            "sitting": 0.047588279,
            "upright": 1.0,
            "sitting_posture": 1.0,
        },
    ),
    ("balance_simple", "A"): (
        0.980327869,
        {"small_control": 0.980327869, "stand_reward": 1.0, "dont_move": 1.0, "standing": 1.0, "upright": 1.0},
    ),
    ("balance_simple", "B"): (
        0.881791294,
        {"small_control": 0.930519563, "stand_reward": 1.0, "dont_move": 0.947633268, "standing": 1.0, "upright": 1.0},
    ),
    ("balance_hard", "A"): (
        0.980327869,
        {"small_control": 0.980327869, "stand_reward": 1.0, "dont_move": 1.0, "standing": 1.0, "upright": 1.0},
    ),
    ("balance_hard", "B"): (
        0.881791294,
        {"small_control": 0.930519563, "stand_reward": 1.0, "dont_move": 0.947633268, "standing": 1.0, "upright": 1.0},
    ),
    ("stair", "A"): (
        0.163387978,
        {"stand_reward": 1.0, "small_control": 0.980327869, "move": 0.166666667, "standing": 1.0, "upright": 1.0},
    ),
    ("stair", "B"): (
        0.462024196,
        {"stand_reward": 1.0, "small_control": 0.930519563, "move": 0.496522819, "standing": 1.0, "upright": 1.0},
    ),
    ("slide", "A"): (
        0.163387978,
        {"stand_reward": 1.0, "small_control": 0.980327869, "move": 0.166666667, "standing": 1.0, "upright": 1.0},
    ),
    ("slide", "B"): (
        0.462024196,
        {"stand_reward": 1.0, "small_control": 0.930519563, "move": 0.496522819, "standing": 1.0, "upright": 1.0},
    ),
    ("pole", "A"): (
        0.573497268,
        {
            "stand_reward": 1.0,
            "small_control": 0.980327869,
            "move": 0.166666667,
            "standing": 1.0,
            "upright": 1.0,
            "collision_discount": 1.0,
        },
    ),
    ("pole", "B"): (
        0.87722507,
        {
            "stand_reward": 0.997368789,
            "small_control": 0.930519563,
            "move": 0.826378971,
            "standing": 0.997368789,
            "upright": 1.0,
            "collision_discount": 1.0,
        },
    ),
}
SUCCESS_BARS = {
    "stand": 800,
    "walk": 700,
    "run": 700,
    "reach": 12000,
    "hurdle": 700,
    "crawl": 700,
    "maze": 1200,
    "sit_simple": 750,
    "sit_hard": 750,
    "balance_simple": 800,
    "balance_hard": 800,
    "stair": 700,
    "slide": 700,
    "pole": 700,
}
# Termination steps of upstream's h1hand-run-v0 from the same initial state (reset(seed=s)) and actions, seeds 0-3.
UPSTREAM_RUN_TERMINATION = {"zero": [71, 64, 70, 69], "keyframe": [127, 85, 105, 87]}
# ... and under uniform random actions in [-1, 1] (np.random.default_rng(s), 1000 x 61 float32 draws), seeds 0-9.
# Upstream against itself with qpos moved by 1e-9 after the reset: 116 144 47 45 50 52 67 66 47 58.
UPSTREAM_RUN_RANDOM_TERMINATION = [115, 145, 47, 45, 50, 52, 67, 66, 47, 58]
# Constructed states in which only a hand's thumb tip or the torso (mesh hulls) touches a wall, maze block or pole:
# the keyframe posture moved by (x, y), yawed, pitched forward, with the given arm joints, zero velocity and ctrl.
# Each lies 2 mm beyond the first contact on the way towards the prop, where upstream's discount drops to 0.1.
# Upstream's reward there (maze at stage 0), read once with HumanoidBench; the fitted primitives miss each contact.
_ARMS_BACK = {
    "left_shoulder_pitch": 0.5,
    "right_shoulder_pitch": 0.5,
    "left_shoulder_roll": 0.3,
    "right_shoulder_roll": -0.3,
    "left_elbow": 1.5,
    "right_elbow": 1.5,
}
UPSTREAM_CONTACT_STATES = [
    # task, robot body, prop geom, (x, y, yaw, pitch), joints, upstream reward (discount 0.1)
    (
        "hurdle",
        "torso_link",
        "left_barrier_collision",
        (2.402, -3.9566, -1.583, 0.593),
        _ARMS_BACK,
        0.014365724459017903,
    ),
    (
        "hurdle",
        "rh_thdistal",
        "left_barrier_collision",
        (5.808, -3.9669, -1.031, 0.0),
        {"right_shoulder_pitch": -1.32, "right_shoulder_roll": 0.16, "right_elbow": 0.47},
        0.016174863387978144,
    ),
    ("maze", "torso_link", "block_collision_30", (-0.4972, 2.6778, 2.546, 0.582), _ARMS_BACK, 0.023488021304490715),
    ("maze", "lh_thdistal", "block_collision_62", (1.926, -2.5383, 0.462, 0.29), _ARMS_BACK, 0.025879781422696986),
    ("pole", "torso_link", "pole_r11_c3", (10.6213, -0.8722, -0.066, 0.514), _ARMS_BACK, 0.05334571659316642),
    (
        "pole",
        "rh_thdistal",
        "pole_r1_c1",
        (1.2666, 1.7016, 2.685, 0.0),
        {"left_shoulder_pitch": -1.31, "left_shoulder_roll": 0.56, "left_elbow": -0.14},
        0.05685792349726776,
    ),
]
DISCOUNT_KEYS = {"hurdle": "wall_collision_discount", "maze": "wall_collision_discount", "pole": "collision_discount"}
TOL = 1e-6


def make(task: str, **kwargs) -> H1HandEnv:
    return gym.make(f"h1hand-{task}", **kwargs).unwrapped


def gaussian(distance_over_margin: float) -> float:
    """dm_control's gaussian sigmoid with value 0.1 at the margin, by hand."""
    return math.exp(-0.5 * (distance_over_margin * math.sqrt(-2 * math.log(0.1))) ** 2)


def fixed_state(env: H1HandEnv, state: str) -> None:
    """State A or B of the reference on ``env``'s task (see the module docstring)."""
    model, data = env.model, env.data
    mujoco.mj_resetData(model, data)
    data.qpos[:] = env.init_qpos
    if state == "B":
        data.qpos[0] += 0.05
        data.qpos[2] -= 0.03
        data.qpos[3:7] = (math.cos(0.1), 0.0, math.sin(0.1), 0.0)
        data.qvel[0:6] = (0.4, -0.2, 0.05, 0.1, -0.2, 0.05)
        data.qvel[6:75] = 0.1
        low, high = model.actuator_ctrlrange.T
        data.ctrl[:] = (low + high) / 2 + 0.25 * (high - low) / 2
    if isinstance(env.task, tasks.Maze):
        env.task.reset_state()
    if isinstance(env.task, tasks.Reach):
        env.task.set_goal(data, np.array([0.5, 0.3, 1.0]))
    mujoco.mj_forward(model, data)


def place(env: H1HandEnv, x: float, y: float, velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
    """The keyframe posture shifted by (x, y), the whole robot moving at ``velocity``, zero ctrl."""
    model, data = env.model, env.data
    mujoco.mj_resetData(model, data)
    data.qpos[:] = env.init_qpos
    data.qpos[0] += x
    data.qpos[1] += y
    data.qvel[0:3] = velocity
    mujoco.mj_forward(model, data)


def pose(env: H1HandEnv, x: float, y: float, yaw: float, pitch: float, joints: dict[str, float]) -> None:
    """The keyframe posture moved by (x, y), turned by ``yaw`` about z then pitched by ``pitch`` about the
    body's y axis, with ``joints`` set; zero velocity and ctrl."""
    model, data = env.model, env.data
    mujoco.mj_resetData(model, data)
    data.qpos[:] = env.init_qpos
    data.qpos[0] += x
    data.qpos[1] += y
    quat = np.zeros(4)
    mujoco.mju_mulQuat(
        quat,
        np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]),
        np.array([math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0]),
    )
    data.qpos[3:7] = quat
    for name, value in joints.items():
        data.qpos[model.jnt_qposadr[model.joint(name).id]] = value
    mujoco.mj_forward(model, data)


def robot_prop_contacts(env: H1HandEnv) -> set[tuple[str, str]]:
    """(robot body, prop geom) of every active contact between the robot and a prop other than the floor."""
    model, data = env.model, env.data
    robot = model.body("pelvis").id
    pairs = set()
    for g1, g2 in data.contact.geom[: data.ncon]:
        ours = [g for g in (g1, g2) if model.body_rootid[model.geom_bodyid[g]] == robot]
        if len(ours) == 1:
            other = g2 if ours[0] == g1 else g1
            if model.geom(other).name != "floor":
                pairs.add((model.body(model.geom_bodyid[ours[0]]).name, model.geom(other).name))
    return pairs


def touched(env: H1HandEnv) -> set[str]:
    """Names of the props' geoms (floor excluded) in an active contact."""
    model, data = env.model, env.data
    robot = model.body("pelvis").id
    geoms = data.contact.geom[: data.ncon].ravel()
    names = {model.geom(g).name for g in geoms if model.body_rootid[model.geom_bodyid[g]] != robot}
    return names - {"floor"}


# --- the two fixed states ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("task,state", sorted(UPSTREAM_FIXED_STATES))
def test_fixed_state_reward_and_info_match_upstream(task, state):
    env = make(task)
    fixed_state(env, state)
    reward, info = env.task.reward(env.data)
    expected_reward, expected_info = UPSTREAM_FIXED_STATES[task, state]
    assert reward == pytest.approx(expected_reward, abs=TOL)
    assert set(info) == set(expected_info)
    for key, value in expected_info.items():
        assert info[key] == pytest.approx(value, abs=TOL), key
    assert not env.task.terminated(env.data)


@pytest.mark.parametrize(
    "task,body,prop,placement,joints,upstream_reward",
    UPSTREAM_CONTACT_STATES,
    ids=[f"{case[0]}-{case[1]}" for case in UPSTREAM_CONTACT_STATES],
)
def test_hand_or_torso_touching_a_wall_or_pole_discounts_as_upstream(
    task, body, prop, placement, joints, upstream_reward
):
    env = make(task)
    pose(env, *placement, joints)
    if isinstance(env.task, tasks.Maze):
        env.task.reset_state()
    assert robot_prop_contacts(env) == {(body, prop)}
    body_id = env.model.body(body).id
    (geom,) = [
        g
        for g in range(env.model.ngeom)
        if env.model.geom_bodyid[g] == body_id and env.model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
    ]
    assert any(geom in pair for pair in env.data.contact.geom[: env.data.ncon])  # the hull itself touches
    reward, info = env.task.reward(env.data)
    assert info[DISCOUNT_KEYS[task]] == 0.1
    assert reward == pytest.approx(upstream_reward, abs=TOL)
    primitive = make(task, collision="primitive")  # the primitive fitted to that hull stays clear of the prop
    pose(primitive, *placement, joints)
    if isinstance(primitive.task, tasks.Maze):
        primitive.task.reset_state()
    assert robot_prop_contacts(primitive) == set()
    assert primitive.task.reward(primitive.data)[1][DISCOUNT_KEYS[task]] == 1.0


def test_success_bars_of_all_tasks():
    assert {task: make(task).success_bar for task in SUCCESS_BARS} == SUCCESS_BARS


# --- special rules -------------------------------------------------------------------------------------------------
def test_maze_stages_and_bonuses_at_each_checkpoint():
    env = make("maze")
    env.task.reset_state()
    for (x, y), stage in zip([(0, 0), (3, 0), (3, 6), (6, 6)], [1, 2, 3, 4], strict=True):
        place(env, x, y)
        reward, info = env.task.reward(env.data)
        assert info["stage_convert_reward"] == 100.0 * stage
        assert info["success_subtasks"] == stage
        assert info["wall_collision_discount"] == 1.0
        # Standing still at the checkpoint it has just reached: proximity to the next one.
        imu = env.data.site_xpos[env.model.site("imu").id, :2]
        distance = np.linalg.norm(tasks.Maze.checkpoints[stage] - imu)
        assert info["checkpoint_proximity_reward"] == pytest.approx(gaussian(distance), rel=1e-9)
        expected_move = 1.0 if stage == 4 else 1 / 6  # standing still; the last stage counts as moving
        assert info["move"] == pytest.approx(expected_move)
        base = 0.2 * info["stand_reward"] * info["small_control"] + 0.4 * info["move"]
        assert reward == pytest.approx(base + 0.4 * info["checkpoint_proximity_reward"] + 100.0 * stage)
    reward, info = env.task.reward(env.data)  # still at (6, 6): nothing more to collect
    assert info["stage_convert_reward"] == 0.0 and info["success_subtasks"] == 4


def test_maze_checkpoint_radius_direction_and_wall_discount():
    env = make("maze")
    env.task.reset_state()
    place(env, 0.45, 0.0)  # 0.45 m from the start checkpoint: radius 0.4, not reached
    assert env.task.reward(env.data)[1]["success_subtasks"] == 0
    place(env, 0.0, 0.0)
    env.task.reward(env.data)
    place(env, 3.0, 0.0, velocity=(0.0, 2.0, 0.0))  # stage 2 walks along +y at 2 m/s
    _, info = env.task.reward(env.data)
    assert info["success_subtasks"] == 2 and info["move"] == pytest.approx(1.0)
    place(env, 1.5, 1.5)  # inside a block
    reward, info = env.task.reward(env.data)
    assert any(name.startswith("block_collision_") for name in touched(env))
    assert info["wall_collision_discount"] == 0.1
    base = 0.2 * info["stand_reward"] * info["small_control"] + 0.4 * info["move"]
    assert reward == pytest.approx(0.1 * (base + 0.4 * info["checkpoint_proximity_reward"]))


def test_hurdle_discount_counts_barrier_contacts_only():
    env = make("hurdle")

    def undiscounted(info):
        return info["small_control"] * info["stand_reward"] * info["move"]

    place(env, 7.0, 0.0)  # the shins cross the first hurdle
    reward, info = env.task.reward(env.data)
    assert "hurdle_1" in touched(env)
    assert info["wall_collision_discount"] == 1.0 and reward == pytest.approx(undiscounted(info))
    for (x, y), barrier in (
        ((3.0, 4.35), "right_barrier_collision"),
        ((3.0, -4.35), "left_barrier_collision"),
        ((-0.42, 0.0), "behind_barrier_collision"),
    ):
        place(env, x, y)
        reward, info = env.task.reward(env.data)
        assert barrier in touched(env)
        assert info["wall_collision_discount"] == 0.1 and reward == pytest.approx(0.1 * undiscounted(info))


def test_pole_discount_counts_pole_contacts_only():
    env = make("pole")

    def undiscounted(info):
        return 0.5 * info["small_control"] * info["stand_reward"] + 0.5 * info["move"]

    place(env, 1.0, 0.75)
    reward, info = env.task.reward(env.data)
    assert "pole_r1_c2" in touched(env)
    assert info["collision_discount"] == 0.1 and reward == pytest.approx(0.1 * undiscounted(info))
    place(env, 1.5, 2.85)  # against the side barrier, between pole rows
    reward, info = env.task.reward(env.data)
    assert touched(env) and not any("pole_r" in name for name in touched(env))
    assert info["collision_discount"] == 1.0 and reward == pytest.approx(undiscounted(info))
    place(env, 0.0, 0.0)
    assert env.task.reward(env.data)[1]["collision_discount"] == 1.0
    env.data.qpos[2] = 0.49
    assert env.task.terminated(env.data)


def _free_qpos(env: H1HandEnv, joint: str) -> int:
    return int(env.model.jnt_qposadr[env.model.joint(joint).id])


@pytest.mark.parametrize("task", ["balance_simple", "balance_hard"])
def test_balance_termination_rules(task):
    env = make(task)
    board = _free_qpos(env, "free_stand_board")
    fixed_state(env, "A")  # feet on the board, board on the sphere (hard: sphere on the floor): allowed
    assert "stand_board_collision" in touched(env) and "pivot_sphere_collision" in touched(env)
    assert not env.task.terminated(env.data)
    # (b) the floor touches something other than the sphere: the board ...
    fixed_state(env, "A")
    env.data.qpos[board : board + 3] = (1.5, 0.0, 0.02)
    mujoco.mj_forward(env.model, env.data)
    assert env.task.terminated(env.data)
    # ... or the robot, standing on the floor beside the board
    fixed_state(env, "A")
    env.data.qpos[0:3] = (1.5, 0.0, 0.98)
    mujoco.mj_forward(env.model, env.data)
    assert env.task.terminated(env.data)
    # (a) the sphere touches something other than the floor and the board: the robot
    fixed_state(env, "A")
    env.data.qpos[0:3] = (-0.05, -0.2, 1.2)  # the left foot and shin sink into the sphere
    env.data.qpos[board : board + 3] = (0.0, 3.0, 0.37)
    mujoco.mj_forward(env.model, env.data)
    pairs = {tuple(sorted(env.model.geom(g).name for g in pair)) for pair in env.data.contact.geom[: env.data.ncon]}
    assert any("pivot_sphere_collision" in pair and "floor" not in pair for pair in pairs)
    assert env.task.terminated(env.data)
    fixed_state(env, "A")
    env.data.qpos[2] = 0.79
    assert env.task.terminated(env.data)


def test_crawl_in_tunnel_indicator():
    env = make("crawl")
    for y, inside in ((0.0, True), (1.0, True), (2.0, False), (-2.0, False)):
        place(env, 5.0, y)
        reward, info = env.task.reward(env.data)
        imu_y = env.data.site_xpos[env.model.site("imu").id, 1]
        assert (abs(imu_y) <= 1.0) == inside
        assert info["in_tunnel"] == float(inside)
        pelvis = env.data.xquat[env.model.body("pelvis").id]
        posture = gaussian(np.linalg.norm(pelvis - np.array([0.75, 0.0, 0.65, 0.0])))
        expected = (
            0.1 * info["small_control"]
            + 0.25 * min(info["crawling"], info["crawling_head"])
            + 0.4 * info["move"]
            + 0.25 * posture
        )
        assert reward == pytest.approx(expected if inside else 0.0)


def test_sit_terms_follow_the_moved_chair():
    env = make("sit_hard")
    chair = _free_qpos(env, "free_chair")

    def sit(chair_pose, robot_xyz):
        fixed_state(env, "A")
        env.data.qpos[chair : chair + 7] = chair_pose
        env.data.qpos[0:3] = robot_xyz
        mujoco.mj_forward(env.model, env.data)
        return env.task.reward(env.data)

    yawed = (1.0, 0.5, 0.0, math.cos(0.6), 0.0, 0.0, math.sin(0.6))  # the chair's yaw is not used
    for chair_pose in ((1.0, 0.5, 0.0, 1.0, 0.0, 0.0, 0.0), yawed):
        reward, info = sit(chair_pose, (1.1, 0.5, 0.70))
        assert info["sitting"] == 1.0 and info["sitting_posture"] == 1.0 and info["upright"] == 1.0
        assert info["sit_reward"] == pytest.approx(1.0)  # on the chair: x offset 0.1 within ±0.19, y offset 0
        assert reward == pytest.approx(info["small_control"] * info["dont_move"])
        # 0.2 beyond the x bounds and 0.1 off in y (each one margin): on_chair = 0.1 * 0.1
        _, info = sit(chair_pose, (1.0 + 0.39, 0.6, 0.60))
        sitting = gaussian(0.08 / 0.2)
        assert info["sitting"] == pytest.approx(sitting)
        assert info["sit_reward"] == pytest.approx(0.5 * sitting + 0.5 * 0.01)
    env = make("sit_simple")  # the fixed chair's body sits at (-0.25, 0, 0)
    fixed_state(env, "A")
    env.data.qpos[0:3] = (-0.25 + 0.39, 0.0, 0.70)
    mujoco.mj_forward(env.model, env.data)
    assert env.task.reward(env.data)[1]["sit_reward"] == pytest.approx(0.5 + 0.5 * 0.1)
    env.data.qpos[2] = 0.49
    assert env.task.terminated(env.data)


def test_reach_reward_terms_by_hand():
    env = make("reach")
    fixed_state(env, "B")
    hand = env.data.site_xpos[env.model.site("left_hand").id]
    env.task.set_goal(env.data, hand + np.array([0.03, 0.0, 0.0]))
    reward, info = env.task.reward(env.data)
    zz = env.data.xmat[env.model.body("pelvis").id, 8]
    motion = float(np.sum(env.data.qvel[:75] ** 2))
    assert info["hand_dist"] == pytest.approx(0.03)
    assert info["reward_close"] == 5.0 and info["reward_success"] == 10.0
    assert reward == pytest.approx(5 * zz - 1e-4 * motion + 15.0)
    env.task.set_goal(env.data, hand + np.array([0.0, 1.01, 0.0]))
    assert env.task.reward(env.data)[1]["reward_close"] == 0.0
    assert not env.task.terminated(env.data)


def test_stair_and_slide_terminate_on_torso_tilt_only():
    for task in ("stair", "slide"):
        env = make(task)
        fixed_state(env, "A")
        env.data.qpos[2] = 0.1  # no height rule
        mujoco.mj_forward(env.model, env.data)
        assert not env.task.terminated(env.data)
        env.data.qpos[3:7] = (math.cos(0.75), 0.0, math.sin(0.75), 0.0)  # torso zz = cos(1.5) < 0.1
        mujoco.mj_forward(env.model, env.data)
        assert env.task.terminated(env.data)


# --- resets and observations -------------------------------------------------------------------------------------
def _expected_reset(env: H1HandEnv, seed: int) -> tuple[np.ndarray, np.random.Generator]:
    """The keyframe plus upstream's noise, drawn from the generator ``reset(seed=seed)`` seeds."""
    rng, _ = gym.utils.seeding.np_random(seed)
    return env.init_qpos + rng.uniform(-0.01, 0.01, env.model.nq), rng


@pytest.mark.parametrize("task", ["run", "balance_hard", "sit_simple"])
def test_reset_noise_on_every_qpos_entry_from_the_seeded_generator(task):
    env = make(task)
    obs, _ = env.reset(seed=11)
    expected, _ = _expected_reset(env, 11)
    np.testing.assert_array_equal(env.data.qpos, expected)  # objects and quaternions included, not renormalised
    assert np.all(env.data.qvel == 0) and np.all(env.data.ctrl == 0)
    assert obs.dtype == np.float32
    np.testing.assert_array_equal(obs, np.concatenate([expected, np.zeros(env.model.nv)]).astype(np.float32))


def test_reset_keyframes_of_the_objects_and_the_balance_root():
    np.testing.assert_allclose(make("balance_simple").init_qpos[:7], (-0.1, 0.0, 1.38, 1.0, 0.0, 0.0, 0.0))
    hard = make("balance_hard")
    # qpos: robot (76), board (7), sphere (7); board before sphere as upstream
    assert _free_qpos(hard, "free_stand_board") == 76 and _free_qpos(hard, "free_rolling_pivot") == 83
    np.testing.assert_allclose(hard.init_qpos[76:], (0, 0, 0.37, 1, 0, 0, 0, 0, 0, 0.17, 1, 0, 0, 0))
    sit = make("sit_hard")
    assert _free_qpos(sit, "free_chair") == 76
    np.testing.assert_allclose(sit.init_qpos[76:], (-0.25, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
    chair = sit.model.body("chair")
    assert chair.mass[0] == pytest.approx(15.748)
    np.testing.assert_allclose(chair.inertia, (1.024485, 0.925289, 0.546398))
    assert hard.model.body("stand_board").mass[0] == pytest.approx(19.8)
    assert hard.model.body("rolling_pivot").mass[0] == pytest.approx(20.579526)


def test_sit_hard_reset_places_the_robot_in_front_of_the_chair():
    env = make("sit_hard")
    for seed in range(3):
        env.reset(seed=seed)
        expected, rng = _expected_reset(env, seed)
        x, y, yaw = rng.uniform(0.2, 0.4), rng.uniform(-0.15, 0.15), rng.uniform(-1.8, 1.8)
        expected[[0, 1]] = x, y
        expected[3:7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        np.testing.assert_array_equal(env.data.qpos, expected)  # root z, joints and chair keep their noise


def test_reach_reset_draws_the_goal_and_observes_it():
    env = make("reach")
    obs, _ = env.reset(seed=4)
    _, rng = _expected_reset(env, 4)
    goal = rng.uniform((-2.0, -2.0, 0.2), (2.0, 2.0, 2.0), size=3)
    np.testing.assert_array_equal(env.task.goal, goal)
    assert obs.shape == (157,)
    np.testing.assert_allclose(obs[151:154], env.data.site_xpos[env.model.site("left_hand").id], rtol=1e-6)
    np.testing.assert_allclose(obs[154:], goal, rtol=1e-6)


# --- the robot's collision model --------------------------------------------------------------------------------------
def _robot_collision_geoms(model: mujoco.MjModel) -> list[int]:
    pelvis = model.body("pelvis").id
    return [
        g for g in range(model.ngeom) if model.body_rootid[model.geom_bodyid[g]] == pelvis and model.geom_contype[g]
    ]


def test_self_collision_pairs_as_upstream():
    model = make("run").model
    geoms = _robot_collision_geoms(model)
    assert len(geoms) == 90
    assert all(
        model.geom_contype[g] == 1 and model.geom_conaffinity[g] == 1
        for g in range(model.ngeom)
        if model.geom_contype[g] or model.geom_conaffinity[g]
    )
    excluded = {
        frozenset((model.exclude_signature[i] >> 16, model.exclude_signature[i] & 0xFFFF))
        for i in range(model.nexclude)
    }
    assert len(excluded) == 4
    counts = {"body-body": 0, "body-hand": 0, "hand-hand": 0}
    for i, a in enumerate(geoms):
        for b in geoms[i + 1 :]:
            body_a, body_b = model.geom_bodyid[a], model.geom_bodyid[b]
            if (
                body_a == body_b
                or model.body_parentid[body_a] == body_b
                or model.body_parentid[body_b] == body_a
                or frozenset((body_a, body_b)) in excluded
            ):
                continue
            hands = sum(collision.is_hand(model.body(body).name) for body in (body_a, body_b))
            counts[("body-body", "body-hand", "hand-hand")[hands]] += 1
    assert counts == {"body-body": 171, "body-hand": 1392, "hand-hand": 2159}  # 3722 as upstream


def test_contact_parameters_per_group():
    model = make("run").model
    for g in _robot_collision_geoms(model):
        hand = collision.is_hand(model.body(model.geom_bodyid[g]).name)
        np.testing.assert_allclose(model.geom_solref[g], (0.005, 1.0) if hand else (0.02, 1.0))
        np.testing.assert_allclose(
            model.geom_solimp[g], (0.5, 0.99, 0.0001, 0.5, 2.0) if hand else (0.9, 0.95, 0.001, 0.5, 2.0)
        )
        np.testing.assert_allclose(model.geom_friction[g], (1.0, 0.005, 0.0001))
        assert model.geom_condim[g] == 3 and model.geom_margin[g] == 0.0


def test_collision_geoms_are_the_packaged_hulls():
    """The 28 mesh geoms place the packaged hull vertices in their bodies as the figures' geom poses do (MuJoCo
    recentres each new mesh and moves the geom frame to match)."""
    model = make("run").model
    meshes = [g for g in _robot_collision_geoms(model) if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH]
    hulls = collision.hulls()
    assert len(meshes) == len(hulls) == 28 and model.nmesh == 22  # the four fingers of a hand share a mesh
    assert {model.body(model.geom_bodyid[g]).name for g in meshes} == set(hulls)
    for g in meshes:
        hull = hulls[model.body(model.geom_bodyid[g]).name]
        mesh = model.geom_dataid[g]
        start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        assert count == len(hull.vertices)
        vertices = model.mesh_vert[start : start + count].astype(float)
        compiled = vertices @ _rotation(model.geom_quat[g]).T + model.geom_pos[g]
        packaged = hull.vertices.astype(float) @ _rotation(hull.quat).T + np.asarray(hull.pos)
        np.testing.assert_allclose(compiled, packaged, atol=1e-7)
    assert sum(len(hull.vertices) for hull in hulls.values()) == 21888


def test_tight_mesh_bounds_find_the_same_contacts():
    """The mesh geoms' bounding radii are their farthest hull vertex (MuJoCo's: the box corners'); the physics
    is the same bit for bit, on a fall with every link in contact."""
    env = make("run")
    loose = scenes.build_spec("run").compile()
    meshes = env.model.geom_type == mujoco.mjtGeom.mjGEOM_MESH
    assert np.all(env.model.geom_rbound[meshes] < loose.geom_rbound[meshes])
    np.testing.assert_array_equal(env.model.geom_rbound[~meshes], loose.geom_rbound[~meshes])
    for g in np.flatnonzero(meshes):
        mesh = env.model.geom_dataid[g]
        start = env.model.mesh_vertadr[mesh]
        vertices = env.model.mesh_vert[start : start + env.model.mesh_vertnum[mesh]].astype(float)
        assert env.model.geom_rbound[g] >= np.linalg.norm(vertices, axis=1).max()
    data = mujoco.MjData(loose)
    env.reset(seed=1)
    data.qpos[:] = env.data.qpos
    mujoco.mj_forward(loose, data)
    rng = np.random.default_rng(1)
    mesh_contacts = 0
    for _ in range(60):
        action = rng.uniform(-1, 1, 61).astype(np.float32)
        env.step(action)
        data.ctrl[:] = env.action_to_ctrl(action)
        mujoco.mj_step(loose, data, nstep=env.frame_skip)
        mesh_contacts += int(meshes[env.data.contact.geom[: env.data.ncon]].any(axis=1).sum())
    assert mesh_contacts > 50
    np.testing.assert_array_equal(env.data.qpos, data.qpos)
    np.testing.assert_array_equal(env.data.qvel, data.qvel)


def _rotation(quat) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=float))
    return mat.reshape(3, 3)


def test_primitive_collision_option():
    env = make("run", collision="primitive")
    geoms = _robot_collision_geoms(env.model)
    assert len(geoms) == 90 and env.model.nmesh == 0
    assert env.collision == "primitive" and make("run").collision == "hull"
    fixed_state(env, "B")  # no contact changes this state's reward
    assert env.task.reward(env.data)[0] == pytest.approx(UPSTREAM_FIXED_STATES["run", "B"][0], abs=TOL)
    with pytest.raises(ValueError, match="collision model"):
        make("run", collision="mesh")


def test_feet_sole_and_sites():
    env = make("run")
    model = env.model
    for side in ("left", "right"):
        site = model.site(f"{side}_foot")
        np.testing.assert_allclose(site.pos, (0.0, 0.0, -0.05))
        assert site.size[0] == pytest.approx(0.001)
        ankle = model.body(f"{side}_ankle_link").id
        (foot,) = [g for g in _robot_collision_geoms(model) if model.geom_bodyid[g] == ankle]
        assert model.geom_type[foot] == mujoco.mjtGeom.mjGEOM_MESH
    fixed_state(env, "A")  # keyframe: ankles level at 0.068951 m, so the soles sit 1.05 mm in the floor
    floor = model.geom("floor").id
    depths = [c.dist for c in env.data.contact[: env.data.ncon] if floor in (c.geom1, c.geom2)]
    assert len(depths) == env.data.ncon == 8  # upstream's 8 contacts, at upstream's depth
    np.testing.assert_allclose(depths, -0.0010488, atol=1e-7)
    assert env.data.site_xpos[model.site("left_foot").id, 2] == pytest.approx(0.018951205, abs=1e-6)
    primitive = make("run", collision="primitive")  # there, each foot is a box on the hull's sole
    model = primitive.model
    for side in ("left", "right"):
        ankle = model.body(f"{side}_ankle_link").id
        (foot,) = [g for g in _robot_collision_geoms(model) if model.geom_bodyid[g] == ankle]
        assert model.geom_type[foot] == mujoco.mjtGeom.mjGEOM_BOX
        low, high = model.geom_pos[foot] - model.geom_size[foot], model.geom_pos[foot] + model.geom_size[foot]
        np.testing.assert_allclose(low, (-0.0953, -0.0135, -0.07), atol=1e-9)  # the 0.29 x 0.027 m sole
        np.testing.assert_allclose(high[:2], (0.1956, 0.0135), atol=1e-9)
    fixed_state(primitive, "A")
    depths = [c.dist for c in primitive.data.contact[: primitive.data.ncon] if floor in (c.geom1, c.geom2)]
    assert len(depths) == 8  # 4 corners per sole
    np.testing.assert_allclose(depths, -0.001049, atol=2e-6)


def test_capsule_fit_rule():
    """Longest axis of the geom-frame box, its full length, mean radius (smaller one for a flat section)."""
    hull = {
        "geom_pos": [0.1, 0.0, 0.0],
        "geom_quat": [1.0, 0.0, 0.0, 0.0],
        "center": [0.0, 0.0, 0.02],
        "half": [0.03, 0.05, 0.2],
        "body_min": [0, 0, 0],
        "body_max": [0, 0, 0],
    }
    capsule = collision.hull_capsule(hull)
    assert capsule.type == "capsule"
    np.testing.assert_allclose(capsule.size[:2], (0.04, 0.16))
    np.testing.assert_allclose(capsule.pos, (0.1, 0.0, 0.02))
    np.testing.assert_allclose(np.abs(capsule.quat), (1.0, 0.0, 0.0, 0.0), atol=1e-12)
    flat = dict(hull, half=[0.02, 0.2, 0.05])  # longest along y, section 0.02 x 0.05
    capsule = collision.hull_capsule(flat)
    np.testing.assert_allclose(capsule.size[:2], (0.02, 0.18))
    axis = np.zeros(9)
    mujoco.mju_quat2Mat(axis, np.asarray(capsule.quat))
    np.testing.assert_allclose(np.abs(axis.reshape(3, 3)[:, 2]), (0.0, 1.0, 0.0), atol=1e-12)
    with pytest.raises(ValueError, match="No hull figures"):
        collision.collision_primitive({"type": "mesh", "body": "nowhere"}, {}, figures()["collision"]["foot_sole"])


# --- dynamics against upstream's termination steps -------------------------------------------------------------
@pytest.mark.parametrize("policy", sorted(UPSTREAM_RUN_TERMINATION))
def test_run_terminates_within_three_steps_of_upstream(policy):
    env = make("run")
    action = np.zeros(61, np.float32) if policy == "zero" else env.keyframe_action()
    for seed, upstream in enumerate(UPSTREAM_RUN_TERMINATION[policy]):
        env.reset(seed=seed)
        step = 1
        while not env.step(action)[2] and step < 200:
            step += 1
        assert abs(step - upstream) <= 3, (seed, step, upstream)


def test_run_random_actions_terminate_within_five_steps_of_upstream():
    """Flailing (uniform random actions in [-1, 1]) brings every link into contact; the hulls keep the falls
    upstream's. Chaos spreads the steps a little (upstream against itself with qpos moved by 1e-9: 1 step on
    2 of 10 seeds), so 8 of 10 are asked for."""
    env = make("run")
    steps = []
    for seed in range(10):
        actions = np.random.default_rng(seed).uniform(-1, 1, (1000, 61)).astype(np.float32)
        env.reset(seed=seed)
        step = 1
        while not env.step(actions[step - 1])[2] and step < 300:
            step += 1
        steps.append(step)
    close = [abs(a - b) <= 5 for a, b in zip(steps, UPSTREAM_RUN_RANDOM_TERMINATION, strict=True)]
    assert sum(close) >= 8, (steps, UPSTREAM_RUN_RANDOM_TERMINATION)


# --- scene geometry ---------------------------------------------------------------------------------------------------
def _surface_z(env: H1HandEnv, x: float, y: float) -> float:
    """Height of the highest surface under (x, y), with the robot moved out of the way."""
    mujoco.mj_resetData(env.model, env.data)
    env.data.qpos[:] = env.init_qpos
    env.data.qpos[0:2] = (-60.0, -60.0)
    mujoco.mj_forward(env.model, env.data)
    geom = np.array([-1], dtype=np.int32)
    distance = mujoco.mj_ray(env.model, env.data, np.array([x, y, 10.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geom)
    return 10.0 - distance


@pytest.mark.parametrize(
    "task,points",
    [
        ("hurdle", [((7.0, 0.0), 0.375), ((70.0, 4.0), 0.375), ((10.0, 0.0), 0.0), ((10.0, 4.6), 2.0)]),
        ("stair", [((0.6, 0.0), 0.18), ((1.2, 0.0), 0.36), ((3.2, 4.9), 0.9), ((6.2, 0.0), 0.0), ((23.8, 0.0), 0.18)]),
        # the slide: 0.35 slope up from x = 0.3 to a 1.75 m ridge at 5.3, down to the floor at 10.3, repeated
        (
            "slide",
            [
                ((2.8, 0.0), 0.875),
                ((5.3, 0.0), 1.75),
                ((7.8, 3.0), 0.875),
                ((10.3, 0.0), 0.0),
                ((85.3, 0.0), 1.75),
                ((90.5, 0.0), 0.0),
            ],
        ),
        ("crawl", [((10.0, 0.0), 1.55), ((1.0, 0.0), 0.0), ((10.0, 1.3), 1.55)]),
        ("maze", [((0.0, 0.0), 0.0), ((1.5, 1.5), 1.2), ((4.5, 4.5), 1.2), ((6.0, 3.0), 0.0)]),
        ("pole", [((1.0, 0.75), 2.0), ((2.0, 0.0), 2.0), ((1.5, 0.0), 0.0), ((20.0, 3.1), 2.0)]),
    ],
)
def test_scene_surfaces(task, points):
    env = make(task)
    for (x, y), height in points:
        assert _surface_z(env, x, y) == pytest.approx(height, abs=1e-6), (x, y)
