"""TDMPCPC2 behaves like any Stable-Baselines3 algorithm."""

import os

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import VecNormalize

from sb3_tdmpc_pc2 import TDMPC2, TDMPCPC2, PlannerReplayBuffer, TDMPCPolicy


def parameters(model):
    return th.cat([p.detach().flatten() for p in model.policy.parameters()])


def test_env_string_alone_and_defaults():
    model = TDMPCPC2("Pendulum-v1", model_size=1)
    assert isinstance(model.policy, TDMPCPolicy)
    assert isinstance(model.replay_buffer, PlannerReplayBuffer)
    assert model.gamma == pytest.approx(0.975)  # L = 200
    assert model.learning_starts == 1000  # max(1000, 5 L)
    assert model.planner_config.iterations == 6 and model.planner_config.num_samples == 512
    assert model.policy.size.latent_dim == 128
    default = TDMPCPC2("TDMPCPolicy", "Pendulum-v1", discount=0.9, learning_starts=50)
    assert default.gamma == 0.9 and default.learning_starts == 50
    assert default.policy.size.latent_dim == 512 and default.policy.size.num_q == 5  # the 5M default
    assert TDMPC2("Pendulum-v1", model_size=1).prior_coef == 0.0


def test_learn_with_callbacks_progress_bar_and_csv_logger(tmp_path, tiny_kwargs):
    model = TDMPCPC2("Pendulum-v1", seed=0, **tiny_kwargs)
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    eval_env = gym.make("Pendulum-v1")
    callbacks = [
        EvalCallback(eval_env, eval_freq=150, n_eval_episodes=1, log_path=str(tmp_path / "eval")),
        CheckpointCallback(save_freq=200, save_path=str(tmp_path / "ckpt"), name_prefix="tdmpc"),
    ]
    model.learn(400, callback=callbacks, progress_bar=True, log_interval=1)
    assert model.num_timesteps == 400
    assert os.path.exists(tmp_path / "eval" / "evaluations.npz")
    assert os.path.exists(tmp_path / "ckpt" / "tdmpc_200_steps.zip")
    header = (tmp_path / "log" / "progress.csv").read_text().splitlines()[0].split(",")
    for key in [
        "train/consistency_loss",
        "train/reward_loss",
        "train/value_loss",
        "train/pi_loss",
        "train/prior_loss",
        "train/prior_active",
        "train/q_scale",
        "train/grad_norm",
        "rollout/plan_std",
    ]:
        assert key in header, key
    # 10 pretraining updates at the first update, then one per step: 300 steps after the seed phase.
    assert model._n_updates == 10 + 299


def test_tensorboard_logging(tmp_path, tiny_kwargs):
    pytest.importorskip("tensorboard")
    model = TDMPCPC2("Pendulum-v1", tensorboard_log=str(tmp_path), **tiny_kwargs)
    model.learn(220, log_interval=1)
    runs = os.listdir(tmp_path)
    assert runs and any(f.startswith("events") for f in os.listdir(tmp_path / runs[0]))


def test_vec_env_with_several_envs_and_evaluate_policy(tiny_kwargs):
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    model = TDMPCPC2("TDMPCPolicy", env, **tiny_kwargs)
    model.learn(300)
    assert model.num_timesteps == 300 and model.replay_buffer.n_envs == 2
    assert model.replay_buffer.size() == 150
    mean_reward, _ = evaluate_policy(model, env, n_eval_episodes=2)
    assert -2000 < mean_reward <= 0


def test_vec_normalize(tiny_kwargs):
    env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=0))
    model = TDMPCPC2("TDMPCPolicy", env, **tiny_kwargs)
    model.learn(250)
    # The buffer keeps the original observations (cos, sin in [-1, 1], velocity in [-8, 8]).
    stored = model.replay_buffer.observations[:250, 0]
    np.testing.assert_allclose(stored[:, 0] ** 2 + stored[:, 1] ** 2, 1.0, atol=1e-4)
    sample = model.replay_buffer.sample(8, env=env)
    assert np.isfinite(sample.observations.numpy()).all()


def test_same_seed_same_parameters(tiny_kwargs):
    runs = []
    for _ in range(2):
        model = TDMPCPC2("Pendulum-v1", seed=7, **tiny_kwargs)
        model.learn(160)
        runs.append(parameters(model))
    th.testing.assert_close(runs[0], runs[1], rtol=0, atol=0)
    other = TDMPCPC2("Pendulum-v1", seed=8, **tiny_kwargs)
    other.learn(160)
    assert not th.equal(runs[0], parameters(other))


def test_save_load_predicts_identically_and_continues_training(tmp_path, tiny_kwargs):
    model = TDMPCPC2("Pendulum-v1", seed=1, **tiny_kwargs)
    model.learn(200)
    model.policy.scale.value.fill_(3.5)
    path = tmp_path / "model.zip"
    model.save(path)
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]
    loaded = TDMPCPC2.load(path, env=model.get_env())
    th.testing.assert_close(parameters(model), parameters(loaded))
    assert loaded.policy.scale.value.item() == 3.5
    assert loaded.gamma == model.gamma and loaded.planner_config == model.planner_config
    opt_a, opt_b = model.policy.model_optimizer.state_dict(), loaded.policy.model_optimizer.state_dict()
    th.testing.assert_close(opt_a["state"][0]["exp_avg"], opt_b["state"][0]["exp_avg"])
    assert [g["lr"] for g in opt_b["param_groups"]] == pytest.approx([3e-4 * 0.3, 3e-4])

    obs = np.random.randn(5, 3).astype(np.float32)
    set_random_seed(0)
    a, state_a = model.predict(obs, deterministic=True)
    set_random_seed(0)
    b, state_b = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(state_a, state_b)

    model.save_replay_buffer(tmp_path / "buffer")
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert loaded.replay_buffer.size() == 200
    before = loaded._n_updates
    loaded.learn(50, reset_num_timesteps=False)
    assert loaded._n_updates == before + 50  # no second pretraining burst
    assert loaded.num_timesteps == 250


def test_load_with_mismatched_env_is_refused(tmp_path, tiny_kwargs):
    model = TDMPCPC2("Pendulum-v1", **tiny_kwargs)
    model.save(tmp_path / "m")
    with pytest.raises(ValueError, match="does not fit the model saved at"):
        TDMPCPC2.load(tmp_path / "m.zip", env=gym.make("MountainCarContinuous-v0"))


class NaNEnv(gym.Env):
    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def __init__(self, bad="obs"):
        self.bad, self.t = bad, 0

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        obs = np.zeros(2, np.float32)
        reward = 0.0
        if self.t == 5:
            if self.bad == "obs":
                obs[0] = np.nan
            else:
                reward = float("inf")
        return obs, reward, False, self.t >= 20, {}


@pytest.mark.parametrize("bad", ["obs", "reward"])
def test_nan_in_observations_or_rewards_is_a_clear_error(bad, tiny_kwargs):
    model = TDMPCPC2(NaNEnv(bad), discount=0.9, **tiny_kwargs)
    with pytest.raises(ValueError, match="Non-finite"):
        model.learn(50)


def test_unsupported_spaces_are_clear_errors():
    with pytest.raises(TypeError, match="Box"):
        TDMPCPC2("CartPole-v1")
    image_env = gym.make("Pendulum-v1")
    image_env.observation_space = gym.spaces.Box(0, 255, (16, 16, 3), np.uint8)
    with pytest.raises(TypeError, match="FlattenObservation"):
        TDMPCPC2(image_env)
    dict_env = gym.make("Pendulum-v1")
    dict_env.observation_space = gym.spaces.Dict({"state": gym.spaces.Box(-1, 1, (3,))})
    with pytest.raises(TypeError, match="FlattenObservation"):
        TDMPCPC2(dict_env)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(num_samples=16, num_elites=32), "num_elites"),
        (dict(horizon=0), "horizon"),
        (dict(num_pi_trajs=600), "num_pi_trajs"),
        (dict(min_std=3.0), "min_std"),
        (dict(discount=1.5), "discount"),
        (dict(model_size=7), "model_size"),
    ],
)
def test_invalid_hyperparameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TDMPCPC2("Pendulum-v1", **kwargs)


def test_env_without_time_limit_needs_a_discount():
    env = NaNEnv()
    with pytest.raises(ValueError, match="discount="):
        TDMPCPC2(env)


def test_episodes_shorter_than_the_horizon_are_a_clear_error(tiny_kwargs):
    class OneStep(NaNEnv):
        def step(self, action):
            return np.zeros(2, np.float32), 0.0, True, False, {}

    model = TDMPCPC2(OneStep(), discount=0.9, **tiny_kwargs)
    with pytest.raises(ValueError, match="horizon"):
        model.learn(150)


def test_evaluation_does_not_disturb_the_rollout_warm_start(tiny_kwargs):
    model = TDMPCPC2("Pendulum-v1", seed=0, **tiny_kwargs)
    model.learn(150)
    warm = model._warm_start.clone()
    evaluate_policy(model, gym.make("Pendulum-v1"), n_eval_episodes=1)
    th.testing.assert_close(model._warm_start, warm)


def test_sac_still_works_side_by_side():
    SAC("MlpPolicy", "Pendulum-v1", learning_starts=10).learn(30)


def test_compile_auto_compiles_long_learn_calls_on_cpu_only(monkeypatch):
    from sb3_tdmpc_pc2 import policy as policy_module
    from sb3_tdmpc_pc2 import update as update_module

    compiled = []

    def fake_compile(fn, enabled, device=None, **options):
        compiled.append((fn.__name__, enabled))
        return fn

    monkeypatch.setattr(update_module, "maybe_compile", fake_compile)
    monkeypatch.setattr(policy_module, "maybe_compile", fake_compile)
    # a cold Inductor cache, whatever earlier tests of this run compiled (they mark configurations warm)
    monkeypatch.setattr(update_module, "cache_is_warm", lambda signature: False)
    model = TDMPCPC2("Pendulum-v1", preset="cpu-demo", learning_starts=100)
    assert model.policy.compile == "auto" and not model._compiled  # eager until a long enough learn
    model._setup_learn(100 + update_module.AUTO_COMPILE_MIN_STEPS - 1)
    assert not model._compiled
    monkeypatch.setattr(update_module, "cxx_compiler_available", lambda: False)
    model._setup_learn(100 + update_module.AUTO_COMPILE_MIN_STEPS)
    assert not model._compiled  # no C++ compiler for Inductor: stays eager
    monkeypatch.setattr(update_module, "cxx_compiler_available", lambda: True)
    compiled.clear()
    model._setup_learn(100 + update_module.AUTO_COMPILE_MIN_STEPS)
    assert model._compiled
    # the whole update as one function, and the whole decision (encode, plan, sample)
    assert {name for name, enabled in compiled if enabled} == {"_fused_update", "planned_action"}
    # a configuration compiled into Inductor's cache before compiles for much shorter runs
    warm = TDMPCPC2("Pendulum-v1", preset="cpu-demo", learning_starts=100)
    monkeypatch.setattr(update_module, "cache_is_warm", lambda signature: True)
    warm._setup_learn(100 + update_module.AUTO_COMPILE_MIN_STEPS_WARM - 1)
    assert not warm._compiled
    warm._setup_learn(100 + update_module.AUTO_COMPILE_MIN_STEPS_WARM)
    assert warm._compiled
    forced = TDMPCPC2("Pendulum-v1", preset="cpu-demo", policy_kwargs=dict(compile=False))
    forced._setup_learn(10 * update_module.AUTO_COMPILE_MIN_STEPS)
    assert not forced._compiled
    with pytest.raises(ValueError, match="compile must be True, False or 'auto'"):
        TDMPCPC2("Pendulum-v1", preset="cpu-demo", policy_kwargs=dict(compile="yes"))


def test_warm_cache_marker_round_trips_per_configuration(tmp_path, monkeypatch):
    from sb3_tdmpc_pc2.compile import cache_is_warm, mark_cache_warm

    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path))
    model = TDMPCPC2("Pendulum-v1", preset="cpu-demo")
    signature = model._compile_signature()
    assert not cache_is_warm(signature)
    mark_cache_warm(signature)
    assert cache_is_warm(signature)
    other = TDMPCPC2("Pendulum-v1", preset="cpu-demo", batch_size=32)
    assert not cache_is_warm(other._compile_signature())  # another shape compiles anew
