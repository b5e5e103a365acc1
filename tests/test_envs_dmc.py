"""Tests of the DeepMind Control environments (``envs.dmc``) under the TD-MPC2 protocol."""

from __future__ import annotations

import functools
import logging
import os
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from dm_control import suite
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import envs
from envs.dmc import DMCEnv, env_dims, env_ids, make_dmc, register
from envs.dmc.tasks import SUITE_TASKS, TASKS

#: Task names of TD-MPC2's published DMControl curves (``tdmpc2_results/*/<name>.csv``).
PAPER_TASKS = (
    "acrobot-swingup", "cartpole-balance", "cartpole-balance-sparse", "cartpole-swingup",
    "cartpole-swingup-sparse", "cheetah-run", "cup-catch", "dog-run", "dog-stand", "dog-trot",
    "dog-walk", "finger-spin", "finger-turn-easy", "finger-turn-hard", "fish-swim", "hopper-hop",
    "hopper-stand", "humanoid-run", "humanoid-stand", "humanoid-walk", "pendulum-swingup",
    "quadruped-run", "quadruped-walk", "reacher-easy", "reacher-hard", "walker-run", "walker-stand",
    "walker-walk",
)  # fmt: skip


@functools.lru_cache(maxsize=1)
def gl_backend_error() -> str | None:
    """Why dm-control cannot render here (``None`` when it can)."""
    env = make_dmc("pendulum-swingup", render_mode="rgb_array", render_height=8, render_width=8)
    env.reset(seed=0)
    try:
        env.render()
    except Exception as error:  # noqa: BLE001 - any OpenGL set-up failure means no usable backend
        return f"no OpenGL backend for MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}: {error}"
    finally:
        env.close()
    return None


def rollout(env: gym.Env, seed: int, actions: np.ndarray) -> tuple[np.ndarray, list[float]]:
    """First observation and rewards of an episode seeded with ``seed`` under fixed ``actions``."""
    first_obs, _ = env.reset(seed=seed)
    rewards = [float(env.step(action)[1]) for action in actions]
    return first_obs, rewards


def test_every_suite_task_is_registered() -> None:
    assert SUITE_TASKS == tuple(suite.ALL_TASKS), "envs/dmc/tasks.py is out of date with dm_control.suite"
    assert len(set(env_ids())) == len(suite.ALL_TASKS) == 51
    assert envs.list_envs("dmc") == env_ids()
    for env_id in env_ids():
        assert gym.spec(env_id).entry_point == "envs.dmc.env:DMCEnv"


def test_paper_names() -> None:
    assert set(PAPER_TASKS) <= set(env_ids())
    assert TASKS["cup-catch"] == ("ball_in_cup", "catch")
    assert TASKS["pointmass-easy"] == ("point_mass", "easy")
    assert TASKS["cartpole-swingup-sparse"] == ("cartpole", "swingup_sparse")
    assert TASKS["finger-turn-hard"] == ("finger", "turn_hard")
    assert TASKS["humanoid-cmu-run"] == ("humanoid_CMU", "run")


def test_register_is_idempotent_and_silent() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        register()
        envs.register_envs()
    assert len([env_id for env_id in gym.registry if env_id in TASKS]) == len(TASKS)


def test_headless_import_and_make_without_warnings() -> None:
    """``import envs`` loads no dm-control; on a display-less machine making a task warns about nothing."""
    code = (
        "import os, sys\n"
        "import envs, gymnasium as gym\n"
        "assert 'dm_control' not in sys.modules and 'shimmy' not in sys.modules\n"
        "env = gym.make('cartpole-swingup')\n"
        "env.reset(seed=0)\n"
        "env.step(env.action_space.sample())\n"
        "print(os.environ['MUJOCO_GL'])\n"
    )
    child_env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY")}
    result = subprocess.run(
        [sys.executable, "-W", "error", "-c", code], env=child_env, capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() in ("egl", "osmesa", "disable")


def test_make_emits_no_warnings() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make("cartpole-swingup")  # with Gymnasium's passive env checker
        env.reset(seed=0)
        for _ in range(3):
            env.step(env.action_space.sample())
        env.close()


def test_spaces_and_observation() -> None:
    env = gym.make("cartpole-swingup")
    assert env.observation_space == gym.spaces.Box(-np.inf, np.inf, (5,), np.float32)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    obs, _ = env.reset(seed=1)
    assert obs.dtype == np.float32 and obs.shape == (5,)
    # Flattened in observation_spec order: position (cart x, pole cos, pole sin), velocity (2).
    unwrapped = env.unwrapped
    assert unwrapped.observation_keys == ("position", "velocity")
    expected = np.concatenate([unwrapped.physics.bounded_position(), unwrapped.physics.velocity()])
    np.testing.assert_array_equal(obs, expected.astype(np.float32))
    obs, *_ = env.step(np.array([0.5], dtype=np.float32))
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)


def test_scalar_observations_are_flattened() -> None:
    env = make_dmc("walker-walk")  # "height" is a scalar observation
    obs, _ = env.reset(seed=0)
    assert obs.shape == (24,) and obs[14] == np.float32(env.physics.torso_height())
    env.close()


def test_episode_truncates_at_500_agent_steps() -> None:
    env = gym.make("pendulum-swingup")
    env.reset(seed=0)
    action = np.zeros(1, dtype=np.float32)
    for step in range(1, 501):
        _, _, terminated, truncated, _ = env.step(action)
        assert not terminated
        assert truncated == (step == 500), step
    assert env.unwrapped.physics.time() == pytest.approx(1000 * env.unwrapped.dm_env.control_timestep())


def test_episode_length_and_action_repeat_kwargs() -> None:
    env = gym.make("pendulum-swingup", episode_length=7, action_repeat=3)
    for _ in range(2):  # the step count restarts on reset
        env.reset()
        flags = [env.step(np.zeros(1, dtype=np.float32))[2:4] for _ in range(7)]
        assert flags == [(False, False)] * 6 + [(False, True)]
        assert env.unwrapped.physics.time() == pytest.approx(21 * env.unwrapped.dm_env.control_timestep())


def test_same_seed_same_episode() -> None:
    actions = np.random.default_rng(0).uniform(-1, 1, size=(20, 1)).astype(np.float32)
    env_a, env_b = gym.make("cartpole-swingup"), gym.make("cartpole-swingup")
    obs_a, rewards_a = rollout(env_a, 7, actions)
    obs_b, rewards_b = rollout(env_b, 7, actions)
    np.testing.assert_array_equal(obs_a, obs_b)
    assert rewards_a == rewards_b
    obs_again, rewards_again = rollout(env_a, 7, actions)  # reseeding the same env reproduces it too
    np.testing.assert_array_equal(obs_again, obs_a)
    assert rewards_again == rewards_a
    obs_other, _ = rollout(env_a, 8, actions[:1])
    assert not np.array_equal(obs_other, obs_a)


@pytest.mark.parametrize("action_repeat", [2, 3])
def test_action_repeat_sums_dm_control_rewards(action_repeat: int) -> None:
    seed = 3
    env = make_dmc("cartpole-swingup", action_repeat=action_repeat)
    raw = suite.load("cartpole", "swingup", task_kwargs={"random": seed})
    obs, _ = env.reset(seed=seed)
    timestep = raw.reset()
    np.testing.assert_array_equal(obs, np.concatenate(list(timestep.observation.values())).astype(np.float32))
    actions = np.random.default_rng(1).uniform(-1, 1, size=(30, 1))
    for action in actions:
        obs, reward, *_ = env.step(action.astype(np.float32))
        raw_rewards = []
        for _ in range(action_repeat):
            timestep = raw.step(action.astype(np.float32))
            raw_rewards.append(timestep.reward)
        assert reward == pytest.approx(sum(raw_rewards), rel=1e-12)
        np.testing.assert_array_equal(obs, np.concatenate(list(timestep.observation.values())).astype(np.float32))
    assert len(set(np.round(raw_rewards, 6))) == action_repeat  # the summed rewards differ: a real sum


def test_actions_are_rescaled_to_actuator_bounds() -> None:
    env = make_dmc("quadruped-walk")  # actuator bounds are not [-1, 1]
    spec = env.dm_env.action_spec()
    assert not np.all(spec.minimum == -1.0)
    env.reset(seed=0)
    for action, expected in ((-1.0, spec.minimum), (1.0, spec.maximum), (0.0, (spec.minimum + spec.maximum) / 2)):
        env.step(np.full(12, action, dtype=np.float32))
        np.testing.assert_allclose(env.physics.data.ctrl, expected, rtol=1e-6)
    env.close()


@pytest.mark.parametrize(("env_id", "dims"), [("dog-run", (223, 38)), ("humanoid-run", (67, 21))])
def test_high_dimensional_dims(env_id: str, dims: tuple[int, int]) -> None:
    assert env_dims(env_id) == dims


@pytest.mark.parametrize("env_id", ["cartpole-swingup", "dog-trot"])
def test_check_env(env_id: str) -> None:
    env = gym.make(env_id).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env, skip_render_check=gl_backend_error() is not None)
        sb3_check_env(env)
    # dm-control observations are unbounded; Gymnasium's checker notes that and nothing else.
    assert {str(w.message) for w in caught} <= {
        "\x1b[33mWARN: A Box observation space minimum value is -infinity. This is probably too low.\x1b[0m",
        "\x1b[33mWARN: A Box observation space maximum value is infinity. This is probably too high.\x1b[0m",
    }
    env.close()


def test_unknown_task_lists_close_matches() -> None:
    with pytest.raises(ValueError, match=r"Unknown DMControl task 'cartpol-swingup'.*cartpole-swingup"):
        make_dmc("cartpol-swingup")
    with pytest.raises(ValueError, match=r"Unknown DMControl task 'humanoid-jog'.*humanoid-run"):
        DMCEnv("humanoid-jog")


def test_render_rgb_array() -> None:
    """Frames come from dm-control's physics (skipped without an OpenGL backend: see MUJOCO_GL)."""
    if gl_backend_error() is not None:
        pytest.skip(gl_backend_error())
    env = gym.make("cartpole-swingup", render_mode="rgb_array", render_height=48, render_width=64)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8
    assert frame.std() > 0  # an actual picture, not a blank buffer
    env.close()


def test_sb3_algorithms_take_the_id_without_warnings() -> None:
    from stable_baselines3 import PPO, SAC

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sac = SAC("MlpPolicy", "cartpole-swingup", learning_starts=8, buffer_size=100, batch_size=8, device="cpu")
        sac.learn(16)
        ppo = PPO("MlpPolicy", "humanoid-run", n_steps=8, batch_size=8, n_epochs=1, device="cpu")
    assert sac.num_timesteps == 16
    assert ppo.env.observation_space.shape == (67,) and ppo.env.action_space.shape == (21,)


def test_cheetah_model_deprecation_is_not_logged(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        make_dmc("cheetah-run").close()
    assert not [r for r in caplog.records if "settotalmass" in r.getMessage()]


def test_docs_table_lists_every_id() -> None:
    page = (Path(__file__).parents[1] / "docs" / "environments" / "dmc.md").read_text()
    section = page.split("## Registered IDs", 1)[1].split("\n## ", 1)[0]
    rows = [line.split("|")[1:5] for line in section.splitlines() if line.startswith("| `")]
    assert [cells[0].strip(" `") for cells in rows] == env_ids(), "regenerate with python -m envs.dmc --markdown"
    dims = {cells[0].strip(" `"): (int(cells[2]), int(cells[3])) for cells in rows}
    assert dims["dog-run"] == (223, 38) and dims["humanoid-run"] == (67, 21) and dims["cartpole-swingup"] == (5, 1)
