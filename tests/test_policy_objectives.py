"""The paper's policy objectives (``policy_objective=``) against hand computations, their gradients,
their selection and persistence in ``TDMPCPC2``, and exploration by the nominal policy."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th

from sb3_tdmpc_pc2 import TDMPC2, TDMPCPC2
from sb3_tdmpc_pc2.losses import (
    POLICY_OBJECTIVES,
    awac_policy_loss,
    behaviour_cloning_policy_loss,
    likelihood_policy_loss,
    policy_loss,
    resolve_policy_objective,
    tdmpc2_policy_loss,
)
from sb3_tdmpc_pc2.math import RunningScale
from sb3_tdmpc_pc2.world_model import WorldModel, resolve_model_size

H, B, OBS, ACT, LATENT = 2, 6, 4, 3, 16
RHO = np.array([1.0, 0.5])  # rho^t, rho = 0.5
TINY = dict(
    model_size=1,
    batch_size=16,
    num_samples=16,
    num_elites=4,
    num_pi_trajs=2,
    iterations=1,
    policy_kwargs=dict(latent_dim=16, mlp_dim=32, enc_dim=32, num_q=2),
)


@pytest.fixture
def world_model(make_world_model):
    return make_world_model(OBS, ACT, LATENT)


@pytest.fixture
def batch():
    g = th.Generator().manual_seed(1)
    latents = th.randn(H, B, LATENT, generator=g).softmax(-1)
    actions = th.rand(H, B, ACT, generator=g) * 2 - 1
    plan_mean = (actions + 0.05 * th.randn(H, B, ACT, generator=g)).clamp(-1, 1)
    plan_std = th.tensor([0.01, 0.3, 1.0]).expand(H, B, ACT).clone()
    eps = th.randn(H, B, ACT, generator=g)
    return latents, actions, plan_mean, plan_std, eps


def fixed_scale(value: float) -> RunningScale:
    scale = RunningScale(tau=0.0)  # tau = 0: update() keeps the value
    scale.value.fill_(value)
    return scale


def q_by_hand(world_model, latents, actions, seed):
    """Q_avg of the two heads that a call seeded with ``seed`` draws first."""
    th.manual_seed(seed)
    with th.no_grad():
        return world_model.q_value(latents, actions, "avg").numpy().astype(np.float64)


def test_objective_names_and_reference_aliases():
    assert resolve_policy_objective("residual") == "tdmpcpc2"
    assert resolve_policy_objective("sac") == "tdmpc2"
    assert resolve_policy_objective("bc_sac") == "tdmpc_bc"
    assert resolve_policy_objective("tdmpc_bc_mean") == "tdmpc_bc_mean"
    assert resolve_policy_objective("bc") == "bc"
    assert resolve_policy_objective("awac") == "awac"
    with pytest.raises(ValueError, match="Unknown policy_objective 'dpo'.*residual"):
        resolve_policy_objective("dpo")
    assert set(POLICY_OBJECTIVES) == {"tdmpcpc2", "tdmpc2", "tdmpc_bc", "tdmpc_bc_mean", "bc", "awac"}


def test_tdmpc2_objective_is_the_q_term_of_the_constrained_one(world_model, batch):
    latents, _, plan_mean, plan_std, eps = batch
    th.manual_seed(4)
    constrained = policy_loss(world_model, latents, plan_mean, plan_std, fixed_scale(3.0), entropy_coef=0.1, eps=eps)
    th.manual_seed(4)
    q_only = tdmpc2_policy_loss(world_model, latents, fixed_scale(3.0), entropy_coef=0.1, eps=eps)
    assert q_only.total.item() == pytest.approx(constrained.q_loss.item(), rel=1e-6)
    assert q_only.prior_loss.item() == 0.0 and not bool(q_only.prior_active)


def test_behaviour_cloning_equals_hand_computation(world_model, batch):
    latents, actions, _, _, eps = batch
    th.manual_seed(5)
    loss = behaviour_cloning_policy_loss(
        world_model, latents, actions, fixed_scale(1.0), entropy_coef=0.1, prior_coef=2.5, eps=eps
    )
    th.manual_seed(5)
    reference_q = tdmpc2_policy_loss(world_model, latents, fixed_scale(1.0), entropy_coef=0.1, eps=eps).total.item()
    pi_action = world_model.policy(latents, eps).action.detach().numpy().astype(np.float64)
    squared = ((pi_action - actions.numpy()) ** 2).sum(-1)  # (H, B): no d/61 factor, no S_q
    expected_prior = float(np.mean(RHO * squared.mean(1)))
    # S_q = 1 is below the threshold 2: the BC term has none, so it is on anyway.
    assert bool(loss.prior_active)
    assert loss.prior_loss.item() == pytest.approx(expected_prior, rel=1e-5)
    assert loss.q_loss.item() == pytest.approx(reference_q, rel=1e-6)
    assert loss.total.item() == pytest.approx(reference_q + 2.5 * expected_prior, rel=1e-5)


def test_bc_likelihood_equals_hand_computation_with_clamp(world_model, batch):
    latents, _, plan_mean, plan_std, eps = batch
    s_q = 4.0
    second = RunningScale(tau=1.0)  # tau = 1: takes this batch's percentile range
    loss = likelihood_policy_loss(world_model, latents, plan_mean, plan_std, fixed_scale(s_q), second, eps=eps)
    pi_action = world_model.policy(latents, eps).action.detach().numpy().astype(np.float64)
    std = np.maximum(plan_std.numpy(), 0.05)
    e = (pi_action - plan_mean.numpy()) / std
    log_mu = ACT * ((-0.5 * e**2 - np.log(std)).sum(-1) - 0.5 * math.log(2 * math.pi))  # (H, B)
    assert (log_mu > 0).any() and (log_mu < 0).any()  # the upper clamp matters in this batch
    clamped = np.clip(log_mu, -50_000.0, 0.0)
    expected = -float(np.mean(RHO * (clamped / s_q).mean(1)))
    assert loss.total.item() == pytest.approx(expected, rel=1e-5)
    assert loss.prior_loss.item() == pytest.approx(expected, rel=1e-5)
    assert loss.q_loss.item() == 0.0
    low, high = np.quantile(clamped[0], [0.05, 0.95])
    assert loss.stats["log_prob_scale"].item() == pytest.approx(max(high - low, 1.0), rel=1e-4)
    assert loss.scale.item() == s_q  # logged and kept, never divided by: S_q is


def test_bc_likelihood_lower_clamp():
    th.manual_seed(0)
    wide = WorldModel(4, 24, resolve_model_size(1, latent_dim=16, mlp_dim=32, enc_dim=32, num_q=2))
    latents = th.randn(1, 3, 16).softmax(-1)
    # pi's fresh output is near 0, the prior sits at 1 with std 0.05: log-likelihood ~ -24 * 24 * 200
    plan_mean, plan_std = th.full((1, 3, 24), 1.0), th.full((1, 3, 24), 0.05)
    eps = th.zeros(1, 3, 24)
    loss = likelihood_policy_loss(wide, latents, plan_mean, plan_std, fixed_scale(2.0), eps=eps)
    assert loss.total.item() == pytest.approx(50_000.0 / 2.0, rel=1e-6)


def test_awac_equals_hand_computation(world_model, batch):
    latents, actions, plan_mean, plan_std, eps = batch
    s_q, lam = 1.5, 1.0 / 3.0
    th.manual_seed(9)
    loss = awac_policy_loss(world_model, latents, actions, fixed_scale(s_q), awac_lambda=lam, eps=eps)
    pi_action = world_model.policy(latents, eps).action.detach()
    # The call draws two heads for Q(z, pi(z)), then two for Q(z, a): replay both draws.
    th.manual_seed(9)
    with th.no_grad():
        q_pi = world_model.q_value(latents, pi_action, "avg").numpy().astype(np.float64)
        q_data = world_model.q_value(latents, actions, "avg").numpy().astype(np.float64)
    weight = np.clip(np.exp((q_pi / s_q - q_data / s_q) / lam), 0.1, 10.0)[..., 0]
    with th.no_grad():
        mu, raw_log_std = (x.numpy().astype(np.float64) for x in world_model.pi(latents).chunk(2, dim=-1))
    e = (actions.numpy() - mu) / (np.exp(raw_log_std) + 1e-8)
    log_pi = ACT * ((-0.5 * e**2 - raw_log_std).sum(-1) - 0.5 * math.log(2 * math.pi))
    expected = float(np.mean(RHO * (-weight * log_pi).mean(1)))
    assert loss.total.item() == pytest.approx(expected, rel=1e-5)
    assert loss.stats["awac_weight"].item() == pytest.approx(weight.mean(), rel=1e-5)
    assert ((weight > 0.1) & (weight < 10.0)).any()


OBJECTIVE_CALLS = {
    "tdmpcpc2": lambda wm, z, a, mu, sd, s: policy_loss(wm, z, mu, sd, s),
    "tdmpc2": lambda wm, z, a, mu, sd, s: tdmpc2_policy_loss(wm, z, s),
    "tdmpc_bc": lambda wm, z, a, mu, sd, s: behaviour_cloning_policy_loss(wm, z, a, s),
    "tdmpc_bc_mean": lambda wm, z, a, mu, sd, s: behaviour_cloning_policy_loss(wm, z, mu, s),
    "bc": lambda wm, z, a, mu, sd, s: likelihood_policy_loss(wm, z, mu, sd, s, RunningScale()),
    "awac": lambda wm, z, a, mu, sd, s: awac_policy_loss(wm, z, a, s),
}


@pytest.mark.parametrize("objective", sorted(OBJECTIVE_CALLS))
def test_only_pi_gets_gradients(world_model, batch, objective):
    latents, actions, plan_mean, plan_std, _ = batch
    latents = latents.clone().requires_grad_(False)
    loss = OBJECTIVE_CALLS[objective](world_model, latents, actions, plan_mean, plan_std, fixed_scale(5.0))
    world_model.zero_grad(set_to_none=True)
    loss.total.backward()
    assert all(p.grad is None for p in world_model.q_ensemble.parameters())
    assert all(p.grad is None for p in world_model.target_q_ensemble.parameters())
    for part in (world_model.encoder, world_model.dynamics, world_model.reward):
        assert all(p.grad is None for p in part.parameters())
    grads = [p.grad for p in world_model.pi.parameters()]
    assert all(g is not None for g in grads) and any(bool(g.abs().sum() > 0) for g in grads)


def test_algorithm_selects_saves_and_loads_the_objective(tmp_path):
    model = TDMPCPC2("Pendulum-v1", policy_objective="bc_sac", seed=0, **TINY)
    assert model.policy_objective == "tdmpc_bc"
    model.save(tmp_path / "bc")
    loaded = TDMPCPC2.load(tmp_path / "bc")
    assert loaded.policy_objective == "tdmpc_bc"
    assert loaded._policy_loss is behaviour_cloning_policy_loss
    assert TDMPC2("Pendulum-v1", **TINY).policy_objective == "tdmpc2"
    with pytest.raises(ValueError, match="use TDMPCPC2"):
        TDMPC2("Pendulum-v1", policy_objective="awac", **TINY)
    with pytest.raises(ValueError, match="Unknown policy_objective"):
        TDMPCPC2("Pendulum-v1", policy_objective="ppo", **TINY)


@pytest.mark.parametrize("objective", ["tdmpc_bc_mean", "bc", "awac"])
def test_each_objective_trains_and_logs(objective, tmp_path):
    import gymnasium as gym
    from stable_baselines3.common.logger import configure

    env = gym.make("Pendulum-v1", max_episode_steps=50)
    model = TDMPCPC2(
        env, policy_objective=objective, learning_starts=100, pretrain_steps=5, discount=0.9, seed=0, **TINY
    )
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(160, log_interval=1)
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    assert {"train/pi_loss", "train/prior_loss", "train/q_scale"} <= set(header)
    extra = {"bc": "train/log_prob_scale", "awac": "train/awac_weight"}.get(objective)
    if extra:
        assert extra in header
    if objective == "tdmpc_bc_mean":  # the squared error is to the stored planner means, not the actions
        data = model.replay_buffer.sample(8)
        latents = model.policy.world_model.encode(data.observations[:-1])
        th.manual_seed(0)
        by_algo = model._policy_objective_loss(latents, data).prior_loss
        th.manual_seed(0)
        by_hand = behaviour_cloning_policy_loss(model.policy.world_model, latents, data.plan_mean, model.policy.scale)
        assert by_algo.item() == pytest.approx(by_hand.prior_loss.item(), rel=1e-6)


class _Recorder:
    """Wraps ``policy.act`` to record whether each call planned, and what it returned."""

    def __init__(self, policy):
        self.calls, self._act = [], policy.act

    def __call__(self, obs, *args, use_planner=None, **kwargs):
        decision = self._act(obs, *args, use_planner=use_planner, **kwargs)
        self.calls.append(
            (use_planner is not False, obs.shape[0], decision.mean.numpy().copy(), decision.std.numpy().copy())
        )
        return decision


def test_nominal_policy_collects_whole_episodes_and_stores_its_gaussian(tmp_path):
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.logger import configure

    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0, env_kwargs=dict(max_episode_steps=20))
    model = TDMPCPC2(env, nominal_policy_prob=0.5, learning_starts=40, pretrain_steps=2, discount=0.9, seed=3, **TINY)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    recorder = _Recorder(model.policy)
    model.policy.act = recorder

    flags = []

    class Flags(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps > 40:
                flags.append((self.model._pi_episodes.copy(), self.locals["dones"].copy()))
            return True

    model.learn(40 + 2 * 200, callback=Flags(), log_interval=1)
    per_step = np.array([f for f, _ in flags])
    dones = np.array([d for _, d in flags])
    # Flags change only at an episode start (the step after a done).
    changed = per_step[1:] != per_step[:-1]
    assert not (changed & ~dones[:-1]).any()
    assert per_step.any() and not per_step.all()  # both kinds of episodes occurred
    log = (tmp_path / "progress.csv").read_text().splitlines()
    column = log[0].split(",").index("rollout/pi_collected_share")
    shares = [float(row.split(",")[column]) for row in log[1:] if row.split(",")[column]]
    assert shares and 0.0 < float(np.mean(shares)) < 1.0


def test_nominal_policy_steps_store_pis_gaussian():
    import gymnasium as gym

    env = gym.make("Pendulum-v1", max_episode_steps=20)  # an episode starts at step 40, when pi takes over
    model = TDMPCPC2(env, nominal_policy_prob=1.0, learning_starts=40, pretrain_steps=2, discount=0.9, seed=0, **TINY)
    recorder = _Recorder(model.policy)
    model.policy.act = recorder
    model.learn(60)
    assert len(recorder.calls) == 20 and not any(planned for planned, *_ in recorder.calls)
    buffer = model.replay_buffer
    np.testing.assert_array_equal(buffer.plan_mean[40:60, 0], np.concatenate([c[2] for c in recorder.calls]))
    np.testing.assert_array_equal(buffer.plan_std[40:60, 0], np.concatenate([c[3] for c in recorder.calls]))


def test_no_nominal_policy_episodes_by_default():
    model = TDMPCPC2("Pendulum-v1", learning_starts=10, pretrain_steps=1, seed=0, **TINY)
    recorder = _Recorder(model.policy)
    model.policy.act = recorder
    model.learn(30)
    assert recorder.calls and all(planned for planned, *_ in recorder.calls)
