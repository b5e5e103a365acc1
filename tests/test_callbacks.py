"""ValueBiasCallback: Q estimate, Monte-Carlo return and bias of the nominal policy, checked by hand."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.logger import configure

from sb3_tdmpc_pc2 import TDMPCPC2
from sb3_tdmpc_pc2.callbacks import ValueBiasCallback
from sb3_tdmpc_pc2.math import symexp

EPISODE_LENGTH, GAMMA = 4, 0.9


class CountingEnv(gym.Env):
    """Constant observation, reward t + 1 at step t, truncated after EPISODE_LENGTH steps."""

    observation_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
    action_space = spaces.Box(-2.0, 2.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.full(3, 0.5, np.float32), {}

    def step(self, action):
        assert self.action_space.contains(action.astype(np.float32))
        self.t += 1
        return np.full(3, 0.5, np.float32), float(self.t), False, self.t >= EPISODE_LENGTH, {}


@pytest.fixture
def model(tiny_kwargs):
    kwargs = {**tiny_kwargs, "policy_kwargs": {**tiny_kwargs["policy_kwargs"], "num_q": 3}}
    model = TDMPCPC2("TDMPCPolicy", CountingEnv(), discount=GAMMA, seed=0, **kwargs)
    # Each Q head puts (all but e^-50 of) its mass on one bin: Q_i = symexp(bins[k_i]).
    ensemble = model.policy.world_model.q_ensemble
    with th.no_grad():
        ensemble.weights[-1].zero_()
        ensemble.biases[-1].zero_()
        for head, k in enumerate([55, 60, 50]):  # bins 1.0, 2.0, 0.0 in symlog space
            ensemble.biases[-1][head, 0, k] = 50.0
    return model


def test_value_bias_equals_hand_computation(model, tmp_path):
    model.set_logger(configure(str(tmp_path), ["csv"]))
    callback = ValueBiasCallback(CountingEnv(), n_eval_episodes=3, log_path=str(tmp_path))
    callback.init_callback(model)
    metrics = callback.evaluate()

    q_hand = (np.expm1(1.0) + np.expm1(2.0) + 0.0) / 3  # all three heads, averaged: 2.7024
    mc_hand = 1 + 2 * GAMMA + 3 * GAMMA**2 + 4 * GAMMA**3  # 8.146
    assert metrics["q_estimate"] == pytest.approx(q_hand, rel=1e-5)
    assert metrics["mc_return"] == pytest.approx(mc_hand, rel=1e-6)
    assert metrics["value_bias_pct"] == pytest.approx(100 * (q_hand - mc_hand) / mc_hand, rel=1e-5)
    assert metrics["mean_reward_pi"] == pytest.approx(10.0)
    assert float(symexp(th.tensor(1.0))) == pytest.approx(np.expm1(1.0))  # bins[55] decodes as assumed

    logged = (tmp_path / "progress.csv").read_text().splitlines()
    header, row = logged[0].split(","), logged[1].split(",")
    assert float(row[header.index("eval/value_bias_pct")]) == pytest.approx(metrics["value_bias_pct"], rel=1e-5)
    saved = np.load(tmp_path / "value_bias.npz")
    assert saved["q_estimate"] == pytest.approx([q_hand], rel=1e-5)


def test_gamma_override_and_planner_return(model, tmp_path):
    model.set_logger(configure(str(tmp_path), ["csv"]))
    callback = ValueBiasCallback(CountingEnv(), n_eval_episodes=1, gamma=0.5, n_planner_episodes=2)
    callback.init_callback(model)
    metrics = callback.evaluate()
    assert metrics["mc_return"] == pytest.approx(1 + 2 * 0.5 + 3 * 0.25 + 4 * 0.125)
    assert metrics["mean_reward"] == pytest.approx(10.0)  # the planner's undiscounted return


def test_during_learn_from_the_training_env_id(tmp_path, tiny_kwargs):
    model = TDMPCPC2("Pendulum-v1", seed=0, **tiny_kwargs)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    callback = ValueBiasCallback(eval_freq=150, n_eval_episodes=1, log_path=str(tmp_path), seed=1)
    model.learn(300, callback=callback)
    saved = np.load(tmp_path / "value_bias.npz")
    np.testing.assert_array_equal(saved["timesteps"], [150, 300])
    assert np.all(saved["mean_reward_pi"] < 0) and np.all(saved["mc_return"] > saved["mean_reward_pi"])
    assert "eval/q_estimate" in (tmp_path / "progress.csv").read_text().splitlines()[0]


def test_rejects_other_algorithms():
    from stable_baselines3 import SAC

    with pytest.raises(TypeError, match="TDMPCPC2"):
        ValueBiasCallback("Pendulum-v1").init_callback(SAC("MlpPolicy", "Pendulum-v1"))


class StartRecordingEnv(CountingEnv):
    """CountingEnv that records the first draw of its RNG at every reset: the episode's initial state."""

    def __init__(self):
        self.starts = []

    def reset(self, *, seed=None, options=None):
        observation, info = super().reset(seed=seed)
        self.starts.append(float(self.np_random.random()))
        return observation, info


def test_each_evaluation_starts_from_new_initial_states(model, tmp_path):
    """Only the callback's first reset is seeded: reseeding at every evaluation would evaluate pi on the same
    n_eval_episodes initial states all run long (a few states' return, not pi's)."""
    model.set_logger(configure(str(tmp_path), ["csv"]))
    env = StartRecordingEnv()
    callback = ValueBiasCallback(env, n_eval_episodes=2, seed=7)
    callback.init_callback(model)
    callback.evaluate()
    callback.evaluate()
    assert len(env.starts) == 4 and len(set(env.starts)) == 4, "an evaluation repeated earlier initial states"
    again = StartRecordingEnv()  # the same seed: the same sequence of initial states (repeatable)
    repeat = ValueBiasCallback(again, n_eval_episodes=2, seed=7)
    repeat.init_callback(model)
    repeat.evaluate()
    repeat.evaluate()
    assert again.starts == env.starts


def test_a_direct_evaluation_logs_the_models_step(model, tmp_path):
    """Called directly (compare's run callback does), not from on_step: the dump is at the model's step."""
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.num_timesteps = 1234
    callback = ValueBiasCallback(CountingEnv(), n_eval_episodes=1)
    callback.init_callback(model)
    callback.evaluate()
    assert callback.history["timesteps"] == [1234]
