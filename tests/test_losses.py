"""The constrained policy loss and the world-model loss against hand computations."""

import math

import numpy as np
import pytest
import torch as th

from sb3_tdmpc_pc2.losses import D_MAX, policy_loss, prior_log_likelihood, td_targets, world_model_loss
from sb3_tdmpc_pc2.math import RunningScale

H, B, OBS, ACT = 2, 5, 4, 3


@pytest.fixture
def world_model(make_world_model):
    return make_world_model(OBS, ACT, 16)


@pytest.fixture
def batch():
    g = th.Generator().manual_seed(1)
    latents = th.randn(H, B, 16, generator=g).softmax(-1)
    plan_mean = th.rand(H, B, ACT, generator=g) * 2 - 1
    plan_std = th.tensor([0.01, 0.3, 1.0]).expand(H, B, ACT).clone()
    eps = th.randn(H, B, ACT, generator=g)
    return latents, plan_mean, plan_std, eps


def fixed_scale(value):
    scale = RunningScale(tau=0.0)  # tau = 0: update() leaves the value as set
    scale.value.fill_(value)
    return scale


def test_prior_log_likelihood_matches_reference():
    actions = th.tensor([0.1, -0.2, 0.9, 0.0, 0.5, -0.5]).reshape(2, 1, 3)
    mu = th.tensor([0.0, 0.0, 1.0, 0.2, 0.4, -0.6]).reshape(2, 1, 3)
    std = th.tensor([0.5, 0.01, 1.0, 7.389, 0.3, 0.05]).reshape(2, 1, 3)
    log_mu = prior_log_likelihood(actions, mu, std, min_std=0.05)
    np.testing.assert_allclose(log_mu.flatten().numpy(), [-15.765178, -2.325446], atol=1e-4)


def test_prior_term_equals_hand_computation(world_model, batch):
    latents, plan_mean, plan_std, eps = batch
    s_q, rho = 3.0, 0.5
    loss = policy_loss(world_model, latents, plan_mean, plan_std, fixed_scale(s_q), rho=rho, prior_coef=1.0, eps=eps)

    actions = world_model.policy(latents, eps).action.detach().numpy().astype(np.float64)
    std = np.maximum(plan_std.numpy(), 0.05)
    expected = 0.0
    for t in range(H):
        per_sample = []
        for b in range(B):
            e = (actions[t, b] - plan_mean[t, b].numpy()) / std[t, b]
            log_mu = ACT * (np.sum(-0.5 * e**2 - np.log(std[t, b])) - 0.5 * math.log(2 * math.pi))
            per_sample.append(log_mu / s_q)
        expected += rho**t * np.mean(per_sample)
    expected = -expected / H
    assert bool(loss.prior_active)
    assert loss.prior_loss.item() == pytest.approx(expected, rel=1e-5)
    assert loss.total.item() == pytest.approx(loss.q_loss.item() + ACT / D_MAX * expected, rel=1e-5)


def test_q_loss_equals_hand_computation(world_model, batch):
    latents, plan_mean, plan_std, eps = batch
    th.manual_seed(5)
    loss = policy_loss(world_model, latents, plan_mean, plan_std, fixed_scale(1.5), entropy_coef=0.1, eps=eps)
    out = world_model.policy(latents, eps)
    th.manual_seed(5)  # the same two random Q heads
    q = world_model.q_value(latents, out.action, "avg").detach()
    per_step = (0.1 * out.log_prob.detach() - q / 1.5).mean(dim=(1, 2))
    expected = (per_step * th.tensor([1.0, 0.5])).mean()
    assert loss.q_loss.item() == pytest.approx(expected.item(), rel=1e-5)


def test_threshold_switches_the_prior_on(world_model, batch):
    latents, plan_mean, plan_std, eps = batch
    off = policy_loss(world_model, latents, plan_mean, plan_std, fixed_scale(2.0), scale_threshold=2.0, eps=eps)
    assert not bool(off.prior_active)
    assert off.prior_loss.item() == 0.0
    assert off.total.item() == off.q_loss.item()
    on = policy_loss(world_model, latents, plan_mean, plan_std, fixed_scale(2.001), scale_threshold=2.0, eps=eps)
    assert bool(on.prior_active)
    assert on.prior_loss.item() != 0.0
    assert on.total.item() == pytest.approx(on.q_loss.item() + ACT / D_MAX * on.prior_loss.item(), rel=1e-6)


def test_scale_is_updated_from_q_at_t0_before_scaling(world_model, batch):
    latents, plan_mean, plan_std, eps = batch
    scale = RunningScale(tau=1.0)  # tau = 1: the value becomes this batch's percentile range
    th.manual_seed(7)
    loss = policy_loss(world_model, latents, plan_mean, plan_std, scale, eps=eps)
    th.manual_seed(7)
    q0 = world_model.q_value(latents, world_model.policy(latents, eps).action, "avg")[0].detach()
    low, high = th.quantile(q0.squeeze(-1), th.tensor([0.05, 0.95]))
    assert loss.scale.item() == pytest.approx(max((high - low).item(), 1.0), rel=1e-5)


def pi_gradients(world_model, loss):
    world_model.zero_grad(set_to_none=True)
    loss.backward()
    return th.cat([p.grad.flatten() for p in world_model.pi.parameters()])


def test_tdmpc2_has_no_prior_gradient(world_model, batch):
    latents, plan_mean, plan_std, eps = batch
    th.manual_seed(3)
    baseline = policy_loss(world_model, latents, plan_mean, plan_std, fixed_scale(5.0), prior_coef=0.0, eps=eps)
    grad_baseline = pi_gradients(world_model, baseline.total)
    th.manual_seed(3)
    q_only = policy_loss(world_model, latents, plan_mean, plan_std, fixed_scale(5.0), prior_coef=0.0, eps=eps)
    grad_q = pi_gradients(world_model, q_only.q_loss)
    th.testing.assert_close(grad_baseline, grad_q)
    th.manual_seed(3)
    constrained = policy_loss(world_model, latents, plan_mean, plan_std, fixed_scale(5.0), prior_coef=1.0, eps=eps)
    assert not th.allclose(pi_gradients(world_model, constrained.total), grad_q)


def test_policy_loss_leaves_q_parameters_without_gradient(world_model, batch):
    latents, plan_mean, plan_std, eps = batch
    loss = policy_loss(world_model, latents, plan_mean, plan_std, fixed_scale(5.0), eps=eps)
    world_model.zero_grad(set_to_none=True)
    loss.total.backward()
    assert all(p.grad is None for p in world_model.q_ensemble.parameters())
    assert all(p.grad is not None for p in world_model.pi.parameters())


def test_td_target_does_not_bootstrap_terminal_steps(world_model):
    next_z = th.randn(H, B, 16).softmax(-1)
    rewards = th.randn(H, B, 1)
    terminated = th.zeros(H, B, 1)
    terminated[-1, :2] = 1.0
    with th.no_grad():
        for weight in world_model.target_q_ensemble.weights:
            weight.normal_(0, 0.3)
    targets = td_targets(world_model, next_z, rewards, terminated, discount=0.9)
    th.testing.assert_close(targets[-1, :2], rewards[-1, :2])
    assert not th.allclose(targets[0], rewards[0])


def test_world_model_loss_weights_and_terms(world_model):
    obs = th.randn(H + 1, B, OBS)
    actions = th.rand(H, B, ACT) * 2 - 1
    rewards = th.randn(H, B, 1)
    loss = world_model_loss(world_model, obs, actions, rewards, th.zeros(H, B, 1), 0.9, consistency_coef=20.0)
    expected = 20.0 * loss.consistency + 0.1 * loss.reward + 0.1 * loss.value
    assert loss.total.item() == pytest.approx(expected.item(), rel=1e-6)
    assert loss.latents.shape == (H, B, 16)
    # consistency = (1/H) sum_t rho^t MSE(d(z_t, a_t), h(s_{t+1})), recomputed by hand.
    with th.no_grad():
        z, by_hand = world_model.encode(obs[0]), 0.0
        for t in range(H):
            z = world_model.next(z, actions[t])
            by_hand += 0.5**t * th.mean((z - world_model.encode(obs[t + 1])) ** 2).item()
    assert loss.consistency.item() == pytest.approx(by_hand / H, rel=1e-5)
