"""Tests of the H1-hand suite: robot figures, passive behaviour against upstream, rewards, IDs, rendering."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import envs
from envs import h1hand
from envs.h1hand import robot, scenes, tasks
from envs.h1hand.env import IMPLEMENTATION, H1HandEnv

FIG = robot.figures()
REPO = Path(__file__).resolve().parents[1]


def make(task: str = "run", **kwargs) -> H1HandEnv:
    return gym.make(f"h1hand-{task}", **kwargs).unwrapped


@pytest.fixture(scope="module")
def run_env() -> H1HandEnv:
    return make("run")


def gaussian_tol(distance_over_margin: float) -> float:
    """dm_control's gaussian sigmoid with value 0.1 at the margin, by hand."""
    return math.exp(-0.5 * (distance_over_margin * math.sqrt(-2 * math.log(0.1))) ** 2)


# --- the robot -----------------------------------------------------------------------------------------------
def test_model_sizes_and_mass(run_env):
    m = run_env.model
    assert (m.nq, m.nv, m.nu, m.ntendon) == (76, 75, 61, 8)
    assert m.body("pelvis").subtreemass[0] == pytest.approx(53.24, rel=0.01)
    names = [m.joint(i).name for i in range(m.njnt)]
    assert names == [j["name"] for j in sorted(FIG["joints"], key=lambda j: j["qpos_index"])]
    for j in FIG["joints"][1:]:
        jnt = m.joint(j["name"])
        assert jnt.qposadr[0] == j["qpos_index"]
        np.testing.assert_allclose(jnt.range, j["range"])  # radians, not degrees
        np.testing.assert_allclose(jnt.axis, np.asarray(j["axis"]) / np.linalg.norm(j["axis"]), atol=1e-6)
        assert m.dof_damping[jnt.dofadr[0]] == pytest.approx(j["damping"])
        assert m.dof_armature[jnt.dofadr[0]] == pytest.approx(j["armature"])


def test_actuators_match_figures(run_env):
    m = run_env.model
    for i, a in enumerate(FIG["actuators"]):
        assert m.actuator(i).name == a["name"]
        assert m.actuator_gainprm[i, 0] == pytest.approx(a["kp"])
        np.testing.assert_allclose(m.actuator_biasprm[i, :3], [0.0, -a["kp"], -abs(a["kv"])])
        np.testing.assert_allclose(m.actuator_ctrlrange[i], a["ctrlrange"])
        np.testing.assert_allclose(m.actuator_forcerange[i], a["forcerange"])
        target = m.tendon(a["target"]).id if a["transmission"] == "tendon" else m.joint(a["target"]).id
        assert m.actuator_trnid[i, 0] == target


def test_spaces_and_action_mapping(run_env):
    obs, _ = run_env.reset(seed=0)
    assert obs.shape == (151,) and obs.dtype == np.float32
    space = run_env.action_space
    assert space.shape == (61,) and space.dtype == np.float32
    assert np.all(space.low == -1) and np.all(space.high == 1)
    low, high = run_env.model.actuator_ctrlrange.T
    np.testing.assert_allclose(run_env.action_to_ctrl(np.zeros(61)), (low + high) / 2)
    np.testing.assert_allclose(run_env.action_to_ctrl(np.ones(61)), high)
    np.testing.assert_allclose(run_env.action_to_ctrl(-2 * np.ones(61)), low)  # clipped
    run_env.step(np.ones(61, dtype=np.float32))
    np.testing.assert_allclose(run_env.data.ctrl, high)


def test_reset_is_keyframe_plus_small_noise(run_env):
    run_env.reset(seed=3)
    offset = run_env.data.qpos[:76] - np.asarray(FIG["keyframe_qpos0"])
    assert np.all(np.abs(offset) <= 0.01) and np.abs(offset).max() > 0.005
    assert np.all(run_env.data.qvel == 0)


# --- passive behaviour, against figures measured on the upstream environment (bands of +-30 %) ----------------
def _episode(env: H1HandEnv, policy, seed: int, steps: int = 300) -> tuple[int | None, float, float | None]:
    env.reset(seed=seed)
    head = env.model.site("head").id
    rng = np.random.default_rng(seed)
    head_reset, head_100 = float(env.data.site_xpos[head, 2]), None
    for t in range(1, steps + 1):
        _, _, terminated, _, _ = env.step(policy(rng))
        if t == 100:
            head_100 = float(env.data.site_xpos[head, 2])
        if terminated:
            return t, head_reset, head_100
    return None, head_reset, head_100


def test_keyframe_hold_stays_up_then_topples(run_env):
    """Upstream: head 1.67 m at reset, ~1.50 m after 100 steps, termination at step ~127."""
    action = run_env.keyframe_action()
    results = [_episode(run_env, lambda rng: action, seed) for seed in range(8)]
    ends = [r[0] for r in results]
    assert all(e is not None for e in ends), ends
    assert 89 <= np.mean(ends) <= 165, ends
    assert all(abs(r[1] - 1.67) < 0.03 for r in results)
    # Upstream falls 27 steps after the 1.50 m reading; compare episodes that last as long.
    still_up = [r[2] for r in results if r[0] >= 120]
    assert still_up and all(1.05 <= h <= 1.95 for h in still_up), still_up


def test_zero_action_falls_at_about_70_steps(run_env):
    """Zero action = mid ctrlrange (the arms swing up); upstream terminates at step ~70."""
    ends = [_episode(run_env, lambda rng: np.zeros(61, np.float32), seed)[0] for seed in range(4)]
    assert all(e is not None and 49 <= e <= 91 for e in ends), ends


def test_random_actions_fall_within_30_to_100_steps(run_env):
    ends = [_episode(run_env, lambda rng: rng.uniform(-1, 1, 61).astype(np.float32), s)[0] for s in range(3)]
    assert all(e is not None and 21 <= e <= 130 for e in ends), ends


# --- rewards against hand computations ------------------------------------------------------------------------
def _pose(env: H1HandEnv, root_z: float, pitch: float = 0.0, vx: float = 0.0, force_on: str | None = None,
          force: float = 0.0) -> None:
    """Keyframe joints, root at ``root_z`` pitched by ``pitch``, the whole robot moving at ``vx``; every
    actuator commanded to its current value (zero force) except ``force_on`` (commanded ``force`` away)."""
    env.reset(seed=0)
    d = env.data
    d.qpos[:76] = FIG["keyframe_qpos0"]
    d.qpos[2] = root_z
    d.qpos[3:7] = [math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0]
    d.qvel[:] = 0.0
    d.qvel[0] = vx
    mujoco.mj_forward(env.model, d)
    d.ctrl[:] = d.actuator_length
    if force_on is not None:
        i = env.model.actuator(force_on).id
        d.ctrl[i] += force / env.model.actuator_gainprm[i, 0]
    mujoco.mj_forward(env.model, d)


def test_stand_reward_is_one_when_tall_upright_and_still():
    env = make("stand")
    _pose(env, root_z=0.95)
    assert env.data.site_xpos[env.model.site("head").id, 2] == pytest.approx(1.65, abs=1e-6)
    reward, info = env.task.reward(env.data)
    assert info["standing"] == pytest.approx(1.0)
    assert info["upright"] == pytest.approx(1.0)
    assert info["small_control"] == pytest.approx(1.0)
    assert info["still"] == pytest.approx(1.0)
    assert reward == pytest.approx(1.0)


def test_walk_reward_terms_match_hand_computation():
    env = make("walk")
    pitch = 0.5
    _pose(env, root_z=0.5, pitch=pitch, vx=0.5, force_on="left_hip_yaw", force=5.0)
    d = env.data
    head_z = d.site_xpos[env.model.site("head").id, 2]
    reward, info = env.task.reward(d)
    standing = gaussian_tol((1.65 - head_z) / (1.65 / 4))
    upright = 1.0 - (0.9 - math.cos(pitch)) / 1.9
    small_control = (4.0 + (60 + (1 - 0.5**2)) / 61) / 5.0
    move = (5 * (1 - 0.5) + 1) / 6
    assert d.actuator_force[0] == pytest.approx(5.0)
    assert info["standing"] == pytest.approx(standing, rel=1e-6)
    assert info["upright"] == pytest.approx(upright, rel=1e-6)
    assert info["small_control"] == pytest.approx(small_control, rel=1e-6)
    assert info["move"] == pytest.approx(move, rel=1e-6)
    assert reward == pytest.approx(standing * upright * small_control * move, rel=1e-6)
    env_run = make("run")
    _pose(env_run, root_z=0.95, vx=2.5)
    assert env_run.task.reward(env_run.data)[1]["move"] == pytest.approx((5 * 0.5 + 1) / 6)


def test_stair_terms_and_termination():
    env = make("stair")
    _pose(env, root_z=0.95, pitch=1.2)
    _, info = env.task.reward(env.data)
    assert info["upright"] == pytest.approx(1.0 - (0.5 - math.cos(1.2)) / 1.9, rel=1e-6)
    assert not env.task.terminated(env.data)
    _pose(env, root_z=0.95, pitch=1.5)  # torso zz = cos(1.5) = 0.07 < 0.1
    assert env.task.terminated(env.data)


def test_sit_reward_on_the_chair():
    env = make("sit_simple")
    _pose(env, root_z=0.60)
    seat = env.data.geom_xpos[env.model.geom("chair_seat").id].copy()
    assert seat[0] == pytest.approx(scenes.CHAIR_POS[0])
    env.data.qpos[0:2] = seat[:2]
    mujoco.mj_forward(env.model, env.data)
    reward, info = env.task.reward(env.data)
    sitting = gaussian_tol((0.68 - 0.60) / 0.2)
    assert info["sitting"] == pytest.approx(sitting, rel=1e-6)
    assert info["on_chair"] == pytest.approx(1.0)
    assert info["posture"] == pytest.approx(1.0)  # head - imu = 0.7 - 0.278 lies in (0.35, 0.45)
    assert reward == pytest.approx(0.5 * sitting + 0.5, rel=1e-6)
    env.data.qpos[0] = seat[0] + 0.39  # 0.2 beyond the +-0.19 bound: on_chair at its margin value 0.1
    mujoco.mj_forward(env.model, env.data)
    assert env.task.reward(env.data)[1]["on_chair"] == pytest.approx(0.1, rel=1e-6)
    _pose(env, root_z=0.45)
    assert env.task.terminated(env.data)


def test_maze_checkpoint_bonus_and_wall_penalty():
    env = make("maze")
    _pose(env, root_z=0.95)
    env.task.reset(env.data, np.random.default_rng(0))
    env.data.qpos[0:2] = scenes.MAZE_CHECKPOINTS[0]
    mujoco.mj_forward(env.model, env.data)
    reward, info = env.task.reward(env.data)
    assert info["checkpoint_bonus"] == 100.0 and info["checkpoint"] == 1.0
    assert info["checkpoint_proximity"] == pytest.approx(1.0)
    assert reward > 100.0
    assert info["collision"] == 0.0
    env.data.qpos[0:2] = (3.5, -0.9)  # the robot overlaps the corridor wall at y = -1
    mujoco.mj_forward(env.model, env.data)
    reward, info = env.task.reward(env.data)
    assert info["collision"] == 1.0 and info["checkpoint_bonus"] == 0.0
    expected = 0.2 * info["standing"] * info["upright"] * info["small_control"] + 0.4 * info["move"]
    assert reward == pytest.approx(0.1 * (expected + 0.4 * info["checkpoint_proximity"]), rel=1e-6)


def test_balance_terminates_when_the_board_leaves_the_sphere():
    env = make("balance_simple")
    env.reset(seed=0)
    assert env.data.site_xpos[env.model.site("head").id, 2] == pytest.approx(1.68 + 0.37, abs=0.03)
    assert not env.task.terminated(env.data)
    adr = env.model.jnt_qposadr[env.model.joint("board_free").id]
    env.data.qpos[adr] = 0.5
    mujoco.mj_forward(env.model, env.data)
    assert env.task.terminated(env.data)


# --- every task, registration, checkers -----------------------------------------------------------------------
OBS_DIMS = {"reach": 157, "sit_hard": 164, "balance_simple": 164, "balance_hard": 177}


def test_task_table_is_consistent():
    assert set(h1hand.TASK_NAMES) == set(tasks.TASKS) == set(scenes.SCENES)
    assert envs.list_envs("h1hand") == [f"h1hand-{t}" for t in h1hand.TASK_NAMES]
    assert {t: tasks.TASKS[t].success_bar for t in ("walk", "stand", "run", "sit_simple", "maze", "pole")} == {
        "walk": 700, "stand": 800, "run": 700, "sit_simple": 750, "maze": 1200, "pole": 700}


@pytest.mark.parametrize("task", h1hand.TASK_NAMES)
def test_each_task_resets_and_steps(task):
    env = gym.make(f"h1hand-{task}")
    assert env.spec.max_episode_steps == 1000
    assert env.spec.kwargs["implementation"] == IMPLEMENTATION == env.unwrapped.metadata["implementation"]
    obs, _ = env.reset(seed=1)
    assert obs.shape == (OBS_DIMS.get(task, 151),) and env.observation_space.contains(obs)
    for _ in range(3):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert np.isfinite(obs).all() and np.isfinite(reward) and not terminated and not truncated
    assert info and all(np.isfinite(v) for v in info.values())
    np.testing.assert_allclose(obs[:76], env.unwrapped.data.qpos[:76], rtol=1e-6, atol=1e-6)


def test_aliases_and_no_upstream_style_ids():
    assert gym.spec("h1hand-sit-simple").kwargs["task"] == "sit_simple"
    assert not any(i.startswith("h1hand-") and i.endswith("-v0") for i in gym.registry)
    before = dict(gym.registry)
    h1hand.register()
    assert dict(gym.registry) == before


@pytest.mark.parametrize("task", ["stand", "run", "sit_hard"])
def test_check_env(task):
    from gymnasium.utils.env_checker import check_env as gym_check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    gym_check_env(make(task), skip_render_check=True)
    sb3_check_env(make(task), warn=True)


def test_sb3_and_tdmpcpc2_accept_the_id():
    from stable_baselines3 import SAC

    model = SAC("MlpPolicy", "h1hand-run", learning_starts=1000, buffer_size=1000)
    model.learn(20)
    assert model.observation_space.shape == (151,) and model.action_space.shape == (61,)
    algo = getattr(pytest.importorskip("sb3_tdmpc_pc2"), "TDMPCPC2", None)
    if algo is None:
        pytest.skip("sb3_tdmpc_pc2.TDMPCPC2 is not in this checkout")
    assert algo("h1hand-run").env.observation_space.shape == (151,)


def test_upstream_ids_keep_working_beside_ours(tmp_path):
    """A stand-in ``humanoid_bench`` registering ``h1hand-<task>-v0``: both sets of IDs resolve, in both
    import orders, with ours the default for the short names."""
    fake = tmp_path / "humanoid_bench"
    fake.mkdir()
    (fake / "__init__.py").write_text(textwrap.dedent("""
        import gymnasium as gym
        for t in ("run", "stand", "sit_simple"):
            gym.register(f"h1hand-{t}-v0", entry_point="gymnasium.envs.classic_control:PendulumEnv")
    """))
    script = textwrap.dedent("""
        import sys, warnings, gymnasium as gym
        warnings.simplefilter("ignore")
        if sys.argv[1] == "upstream_first":
            import humanoid_bench, envs
        else:
            import envs, humanoid_bench
        from envs.h1hand.env import H1HandEnv
        assert type(gym.make("h1hand-run").unwrapped) is H1HandEnv
        assert type(gym.make("h1hand-sit-simple").unwrapped) is H1HandEnv
        assert type(gym.make("h1hand-run-v0").unwrapped).__name__ == "PendulumEnv"
        print("ok")
    """)
    for order in ("upstream_first", "ours_first"):
        out = subprocess.run([sys.executable, "-c", script, order], cwd=REPO, capture_output=True, text=True,
                             env={"PYTHONPATH": f"{tmp_path}:{REPO}", "PATH": "/usr/bin:/bin"}, timeout=120)
        assert out.stdout.strip() == "ok", out.stderr[-2000:]


def test_render_tracking_camera():
    env = make("run", render_mode="rgb_array", width=96, height=72)
    env.reset(seed=0)
    try:
        first = env.render()
    except Exception as exc:  # no OpenGL context on this machine
        pytest.skip(f"rendering unavailable: {exc}")
    assert first.shape == (72, 96, 3) and first.dtype == np.uint8
    assert first.std() > 5  # robot and floor, not a blank frame
    env.data.qpos[0] += 3.0  # the camera follows the robot: the frame barely changes
    mujoco.mj_forward(env.model, env.data)
    moved = env.render()
    assert np.abs(moved.astype(float) - first).mean() < 25
    env.close()


def test_figures_file_is_compact_copy_of_reference():
    reference = REPO.parent / "shared" / "reference" / "h1hand_figures.json"
    if not reference.exists():
        pytest.skip("reference figures not beside the checkout")
    from envs.h1hand.extract_figures import compact

    assert compact(json.loads(reference.read_text())) == FIG
