"""The world-model loss and the constrained policy loss of TD-M(PC)^2, as pure functions."""

from __future__ import annotations

from typing import NamedTuple

import torch as th
import torch.nn.functional as F

from sb3_tdmpc_pc2.math import RunningScale, gaussian_log_prob, soft_cross_entropy
from sb3_tdmpc_pc2.world_model import WorldModel

#: The largest action dimension of the paper's tasks; the prior weight is ``prior_coef * d / D_MAX``.
D_MAX = 61


class WorldModelLoss(NamedTuple):
    total: th.Tensor
    consistency: th.Tensor
    reward: th.Tensor
    value: th.Tensor
    latents: th.Tensor  #: rollout latents z_0..z_{H-1}, (H, B, latent_dim), still attached to the graph


class PolicyLoss(NamedTuple):
    total: th.Tensor
    q_loss: th.Tensor
    prior_loss: th.Tensor  #: the prior term before its weight ``prior_coef * d / 61``; 0 when inactive
    prior_active: th.Tensor  #: whether S_q > scale_threshold (bool tensor)
    log_prob: th.Tensor  #: mean log pi(a)
    scale: th.Tensor  #: S_q after this update


def horizon_weights(rho: float, horizon: int, like: th.Tensor) -> th.Tensor:
    """Temporal weights ``rho^t`` for ``t = 0..horizon-1``."""
    return rho ** th.arange(horizon, device=like.device, dtype=like.dtype)


@th.no_grad()
def td_targets(
    world_model: WorldModel, next_z: th.Tensor, rewards: th.Tensor, terminated: th.Tensor, discount: float
) -> th.Tensor:
    """``r_t + discount * (1 - terminated_t) * min of two random target-Q heads at (z'_t, a' ~ pi(z'_t))``."""
    next_action = world_model.policy(next_z).action
    next_q = world_model.q_value(next_z, next_action, "min", target=True)
    return rewards + discount * (1.0 - terminated) * next_q


def world_model_loss(
    world_model: WorldModel,
    observations: th.Tensor,
    actions: th.Tensor,
    rewards: th.Tensor,
    terminated: th.Tensor,
    discount: float,
    rho: float = 0.5,
    consistency_coef: float = 20.0,
    reward_coef: float = 0.1,
    value_coef: float = 0.1,
) -> WorldModelLoss:
    """TD-MPC2's joint-embedding loss on a batch of sub-trajectories (time-major).

    :param observations: (H + 1, B, obs_dim)
    :param actions: (H, B, action_dim)
    :param rewards: (H, B, 1)
    :param terminated: (H, B, 1), 1 where the transition ended in a true termination (no bootstrap)
    """
    horizon = actions.shape[0]
    bins = (world_model.num_bins, world_model.vmin, world_model.vmax)
    with th.no_grad():
        next_z = world_model.encode(observations[1:])
        targets = td_targets(world_model, next_z, rewards, terminated, discount)

    weights = horizon_weights(rho, horizon, rewards)
    z = world_model.encode(observations[0])
    latents = [z]
    consistency = []
    for t in range(horizon):
        z = world_model.next(z, actions[t])
        consistency.append(F.mse_loss(z, next_z[t]))
        if t < horizon - 1:
            latents.append(z)
    zs = th.stack(latents)
    consistency_loss = (weights * th.stack(consistency)).mean()

    za = th.cat([zs, actions], dim=-1)  # reward and every Q head read the same (z_t, a_t)
    reward_ce = soft_cross_entropy(world_model.reward(za), rewards, *bins).mean(dim=(1, 2))
    reward_loss = (weights * reward_ce).mean()
    q_logits = world_model.q_ensemble(za)  # (num_q, H, B, bins)
    value_ce = soft_cross_entropy(q_logits, targets, *bins)  # one two-hot target, broadcast over the heads
    value_loss = (weights * value_ce.mean(dim=(2, 3))).sum(0).mean() / q_logits.shape[0]

    total = consistency_coef * consistency_loss + reward_coef * reward_loss + value_coef * value_loss
    return WorldModelLoss(total, consistency_loss, reward_loss, value_loss, zs)


def prior_log_likelihood(
    actions: th.Tensor, plan_mean: th.Tensor, plan_std: th.Tensor, min_std: float = 0.05, convention: str = "reference"
) -> th.Tensor:
    """``log mu_t(a_t)`` under the stored planner Gaussian, std floored at ``min_std``, no squash term."""
    std = plan_std.clamp(min=min_std)
    return gaussian_log_prob((actions - plan_mean) / std, std.log(), convention)


def policy_loss(
    world_model: WorldModel,
    latents: th.Tensor,
    plan_mean: th.Tensor,
    plan_std: th.Tensor,
    scale: RunningScale,
    rho: float = 0.5,
    entropy_coef: float = 1e-4,
    prior_coef: float = 1.0,
    scale_threshold: float = 2.0,
    min_std: float = 0.05,
    eps: th.Tensor | None = None,
) -> PolicyLoss:
    """The constrained policy objective (TD-M(PC)^2, Eq. 10), exactly as the reference code.

    ``q_loss = mean_t rho^t mean_b(alpha log pi(a_t) - Q_t / S_q)`` and
    ``prior_loss = -mean_t rho^t mean_b(log mu_t(a_t) / S_q)`` (0 unless ``S_q > scale_threshold``);
    the total is ``q_loss + prior_coef * d / 61 * prior_loss``. Q's parameters get no gradient; the
    running scale ``S_q`` is updated in place from Q at t = 0 before scaling.

    :param latents: detached rollout latents, (H, B, latent_dim)
    :param plan_mean: stored planner means, (H, B, action_dim)
    :param plan_std: stored planner stds, (H, B, action_dim)
    :param eps: fixed policy noise (for tests)
    """
    horizon, action_dim = latents.shape[0], plan_mean.shape[-1]
    out = world_model.policy(latents, eps)
    q = world_model.q_value(latents, out.action, "avg", detach_params=True)
    scale.update(q[0])
    q = scale(q)
    weights = horizon_weights(rho, horizon, q)
    q_loss = (weights * (entropy_coef * out.log_prob - q).mean(dim=(1, 2))).mean()

    prior_active = scale.value > scale_threshold
    log_mu = prior_log_likelihood(out.action, plan_mean, plan_std, min_std, world_model.log_prob_convention)
    prior_loss = -(weights * (log_mu / scale.value).mean(dim=(1, 2))).mean()
    prior_loss = th.where(prior_active, prior_loss, th.zeros_like(prior_loss))
    total = q_loss + prior_coef * (action_dim / D_MAX) * prior_loss
    return PolicyLoss(total, q_loss, prior_loss, prior_active, out.log_prob.mean(), scale.value.clone())
