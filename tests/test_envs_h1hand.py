"""Tests of the H1-hand suite: robot figures, passive behaviour against upstream, rewards, IDs, rendering.

Parity with upstream on identical states and the tasks' special rules: ``test_envs_h1hand_parity.py``.
"""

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
from envs.h1hand import rewards, robot, scenes, tasks
from envs.h1hand.env import IMPLEMENTATION, H1HandEnv
from envs.h1hand.tolerance import tolerance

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


# The hands' smallest principal inertias (kg m^2), at the full precision of the reference figures: the
# figures once rounded them to 1e-6 (to 0, 3e-7, 5e-7 ...) and the builder floored them to a 1 cm sphere.
FINGER_INERTIAS = {
    "thbase": [1.6e-07, 1.6e-07, 1.6e-07],
    "ffknuckle": [3.2e-07, 2.6e-07, 2.6e-07],
    "ffmiddle": [2.7e-06, 2.6e-06, 8.7e-07],
    "ffdistal": [1.28092e-06, 1.12092e-06, 5.3e-07],
    "thhub": [1e-06, 1e-06, 3e-07],
}
# Upstream's 48 finger joints (lh_*, rh_* in qpos order) after one zero-action step from reset(seed=3) on
# h1hand-run (HumanoidBench 791405f on MuJoCo 4.0.1; on its pinned 3.1.6 the same within 1e-10). The floored
# inertias put ours 8.9e-5 rad away; the full-precision ones 5e-11.
UPSTREAM_ZERO_STEP_FINGERS_SEED3 = [
    -0.0880156354, -0.0174414716, -0.0041765752, 0.1686834869, 0.2214710744, 0.2137287558, -0.0028202504,
    0.1713369946, 0.2089263237, 0.226639564, 0.0119023672, 0.1722048249, 0.2199211101, 0.2190019764, 0.0991579996,
    0.0035186672, 0.1570213298, 0.2174960778, 0.2236133952, 0.0039368502, 0.1572314041, -0.0103088285,
    -0.0030135168, 0.1900975061, -0.082559854, -0.0271255325, -2.5532e-06, 0.1648701849, 0.2164717553,
    0.2205986654, -0.0045934792, 0.167803482, 0.2098966208, 0.2277976239, 0.0094003001, 0.1769089785,
    0.2250504103, 0.216558347, 0.1004540169, -0.0046862935, 0.1675858875, 0.2141354063, 0.2233460142,
    0.0095393136, 0.1560984515, -0.0042598893, -0.0125467524, 0.1827391029,
]  # fmt: skip


def test_body_inertials_are_the_figures_unfloored(run_env):
    """Every body's mass, centre of mass, inertia frame and principal inertias compile as the figures give
    them, bit for bit: no floor, no rounding; the finger links' at the reference's full precision."""
    m = run_env.model
    for b in FIG["bodies"]:
        body = m.body(b["name"])
        np.testing.assert_array_equal(body.mass, [b["mass"]], err_msg=b["name"])
        np.testing.assert_array_equal(body.ipos, b["inertia_pos"], err_msg=b["name"])
        np.testing.assert_array_equal(body.iquat, b["inertia_quat"], err_msg=b["name"])
        np.testing.assert_array_equal(body.inertia, b["diag_inertia"], err_msg=b["name"])
    for side in ("lh", "rh"):
        for link, inertia in FINGER_INERTIAS.items():
            np.testing.assert_array_equal(m.body(f"{side}_{link}").inertia, inertia, err_msg=f"{side}_{link}")
    assert m.body_inertia[1:].min() == pytest.approx(1.6e-7)  # the thumb bases'; nothing floored above it


def test_body_inertials_are_the_reference_at_full_precision():
    reference = REPO.parent / "shared" / "reference" / "h1hand_figures.json"
    if not reference.exists():
        pytest.skip("reference figures not beside the checkout")
    bodies = json.loads(reference.read_text())["bodies"]
    assert [b["name"] for b in bodies] == [b["name"] for b in FIG["bodies"]]
    for ours, theirs in zip(FIG["bodies"], bodies, strict=True):
        for field in ("mass", "inertia_pos", "inertia_quat", "diag_inertia"):
            assert ours[field] == theirs[field], (ours["name"], field)


def test_zero_action_step_moves_the_fingers_as_upstream(run_env):
    m = run_env.model
    fingers = [
        m.joint(j["name"]).qposadr[0]
        for j in sorted(FIG["joints"], key=lambda j: j["qpos_index"])
        if j["name"].startswith(("lh_", "rh_"))
    ]
    run_env.reset(seed=3)
    run_env.step(np.zeros(61, np.float32))
    np.testing.assert_allclose(run_env.data.qpos[fingers], UPSTREAM_ZERO_STEP_FINGERS_SEED3, rtol=0, atol=1e-6)


def test_divergence_tool_finds_none_against_itself(run_env):
    """tools.measure_h1hand_divergence on our env against reference runs of our own env: no divergence."""
    from tools.h1hand_upstream_oracle import POLICIES, actions, upstream_side
    from tools.measure_h1hand_divergence import hinge_qpos_indices, measure

    hand, body = hinge_qpos_indices(run_env.model)
    assert (hand.size, body.size) == (48, 21)
    keyframe = run_env.keyframe_action()
    np.testing.assert_array_equal(
        actions("random ±1", 3, keyframe), np.random.default_rng(3).uniform(-1, 1, (1000, 61)).astype(np.float32)
    )
    reference = upstream_side(make("run"), [3], keyframe, chaos=False)
    zero_rows, table = measure(run_env, keyframe, reference, [3])
    assert zero_rows == [(3, 0.0, 0.0, 0.0)]
    assert list(table) == list(POLICIES)
    for runs in table.values():
        assert runs["ours"] == runs["upstream"] and runs["body"] == runs["hand"] == 0.0


def test_spaces_and_action_mapping(run_env):
    obs, _ = run_env.reset(seed=0)
    assert obs.shape == (151,) and obs.dtype == np.float32
    space = run_env.action_space
    assert space.shape == (61,) and space.dtype == np.float32
    assert np.all(space.low == -1) and np.all(space.high == 1)
    low, high = run_env.model.actuator_ctrlrange.T
    # Upstream's mapping: (a + 1) / 2 * (high - low) + low with the bounds cast to float32.
    low32, high32 = low.astype(np.float32), high.astype(np.float32)
    action = np.linspace(-1, 1, 61, dtype=np.float32)
    np.testing.assert_array_equal(run_env.action_to_ctrl(action), (action + 1) / 2 * (high32 - low32) + low32)
    np.testing.assert_allclose(run_env.action_to_ctrl(np.zeros(61)), (low + high) / 2, atol=1e-6)
    np.testing.assert_allclose(run_env.action_to_ctrl(np.ones(61)), high, atol=1e-6)
    np.testing.assert_allclose(run_env.action_to_ctrl(-2 * np.ones(61)), low, atol=1e-6)  # clipped
    np.testing.assert_allclose(run_env.ctrl_to_action(run_env.action_to_ctrl(action)), action, atol=1e-6)
    run_env.step(np.ones(61, dtype=np.float32))
    np.testing.assert_allclose(run_env.data.ctrl, high, atol=1e-6)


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


def test_random_actions_fall_within_20_to_160_steps(run_env):
    """Upstream, seeds 0-2: steps 115, 145, 47 on MuJoCo 4.0.1; 67, 111, 49 on its pinned 3.1.6."""
    ends = [_episode(run_env, lambda rng: rng.uniform(-1, 1, 61).astype(np.float32), s)[0] for s in range(3)]
    assert all(e is not None and 21 <= e <= 160 for e in ends), ends


# --- rewards against hand computations ------------------------------------------------------------------------
@pytest.mark.parametrize(
    "sigmoid,value_at_margin", [("gaussian", 0.1), ("linear", 0.0), ("quadratic", 0.0), ("linear", 0.3)]
)
@pytest.mark.parametrize(
    "bounds,margin", [((0.0, 0.0), 1.0), ((1.65, math.inf), 0.4125), ((-0.19, 0.19), 0.2), ((-1.0, 1.0), 0.0)]
)
def test_tolerance_matches_dm_control(sigmoid, value_at_margin, bounds, margin):
    from dm_control.utils.rewards import tolerance as dm_tolerance

    for x in np.linspace(-3.0, 3.0, 121):
        expected = dm_tolerance(x, bounds=bounds, margin=margin, sigmoid=sigmoid, value_at_margin=value_at_margin)
        assert tolerance(x, bounds, margin, sigmoid, value_at_margin) == pytest.approx(expected, rel=1e-12, abs=1e-15)


def test_tolerance_rejects_bad_arguments():
    with pytest.raises(ValueError, match="Lower bound"):
        tolerance(0.0, bounds=(1.0, 0.0))
    with pytest.raises(ValueError, match="margin"):
        tolerance(0.0, margin=-1.0)
    with pytest.raises(ValueError, match="sigmoid"):
        tolerance(0.0, margin=1.0, sigmoid="cosine")
    with pytest.raises(ValueError, match="value_at_margin"):
        tolerance(0.0, margin=1.0, value_at_margin=0.0)


def test_small_control_is_the_quadratic_tolerance():
    from dm_control.utils.rewards import tolerance as dm_tolerance

    forces = np.linspace(-25.0, 25.0, 61)
    expected = (4 + np.mean(dm_tolerance(forces, margin=10, sigmoid="quadratic", value_at_margin=0))) / 5
    assert rewards.small_control(forces) == pytest.approx(expected, rel=1e-12)


def _pose(
    env: H1HandEnv, root_z: float, pitch: float = 0.0, vx: float = 0.0, force_on: str | None = None, force: float = 0.0
) -> None:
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
    assert info["dont_move"] == pytest.approx(1.0)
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


# --- every task, registration, checkers -----------------------------------------------------------------------
OBS_DIMS = {"reach": 157, "sit_hard": 164, "balance_simple": 164, "balance_hard": 177}


def test_task_table_is_consistent():
    assert set(h1hand.TASK_NAMES) == set(tasks.TASKS) == set(FIG["scenes"])
    assert envs.list_envs("h1hand") == [f"h1hand-{t}" for t in h1hand.TASK_NAMES]


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="Unknown h1hand task"):
        H1HandEnv(task="dance")
    with pytest.raises(ValueError, match="render_mode"):
        H1HandEnv(render_mode="human")
    with pytest.raises(ValueError, match="frame_skip"):
        H1HandEnv(frame_skip=0)
    with pytest.raises(ValueError, match="reset_noise_scale"):
        H1HandEnv(reset_noise_scale=-0.1)
    with pytest.raises(ValueError, match="Unknown h1hand task"):
        scenes.scene_figures("dance")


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


def test_aliases_and_upstream_style_ids():
    assert gym.spec("h1hand-sit-simple").kwargs["task"] == "sit_simple"
    versioned = sorted(i for i in gym.registry if i.startswith("h1hand-") and i.endswith("-v0"))  # no upstream here
    assert versioned == sorted(f"h1hand-{task}-v0" for task in h1hand.TASK_NAMES)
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
    (fake / "__init__.py").write_text(
        textwrap.dedent("""
        import gymnasium as gym
        for t in ("run", "stand", "sit_simple"):
            gym.register(f"h1hand-{t}-v0", entry_point="gymnasium.envs.classic_control:PendulumEnv")
    """)
    )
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
        out = subprocess.run(
            [sys.executable, "-c", script, order],
            cwd=REPO,
            capture_output=True,
            text=True,
            env={"PYTHONPATH": f"{tmp_path}:{REPO}", "PATH": "/usr/bin:/bin"},
            timeout=120,
        )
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
    reference = REPO.parent / "shared" / "reference"
    robot_figures, task_figures = reference / "h1hand_figures.json", reference / "humanoidbench_tasks.json"
    if not (robot_figures.exists() and task_figures.exists()):
        pytest.skip("reference figures not beside the checkout")
    from tools.extract_h1hand_figures import compact_all

    assert compact_all(json.loads(robot_figures.read_text()), json.loads(task_figures.read_text())) == FIG


def test_hulls_file_is_compact_copy_of_reference():
    hull_figures = REPO.parent / "shared" / "reference" / "h1hand_collision_hulls.json"
    if not hull_figures.exists():
        pytest.skip("reference hull figures not beside the checkout")
    from envs.h1hand.collision import HULLS_PATH
    from tools.extract_h1hand_hulls import compact

    expected = compact(json.loads(hull_figures.read_text()), FIG)
    with np.load(HULLS_PATH) as shipped:
        assert sorted(shipped.files) == sorted(expected)
        for key, value in expected.items():
            np.testing.assert_array_equal(shipped[key], value, err_msg=key)
