"""The world-model loss and the policy objectives of TD-M(PC)^2 and of the paper's baselines, as pure functions.

Policy objectives (``TDMPCPC2(policy_objective=...)``; the reference config's ``actor_mode`` in brackets):
:func:`policy_loss` (``"tdmpcpc2"``, [residual]), :func:`tdmpc2_policy_loss` (``"tdmpc2"``, [sac]),
:func:`behaviour_cloning_policy_loss` (``"tdmpc_bc"`` [bc_sac] and ``"tdmpc_bc_mean"``),
:func:`likelihood_policy_loss` (``"bc"``, [bc]) and :func:`awac_policy_loss` (``"awac"``, [awac]).
"""

from __future__ import annotations

from typing import NamedTuple

import torch as th
import torch.nn.functional as F

from sb3_tdmpc_pc2.math import RunningScale, gaussian_log_prob, soft_cross_entropy
from sb3_tdmpc_pc2.world_model import PolicyOutput, WorldModel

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
    stats: dict[str, th.Tensor] | None = None  #: objective-specific figures to log (e.g. ``awac_weight``)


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


class _QTerm(NamedTuple):
    policy: PolicyOutput  #: pi's sample at the latents
    q: th.Tensor  #: Q_avg(z_t, pi(z_t)) / S_q, (H, B, 1), gradient only through the action
    weights: th.Tensor  #: rho^t, (H,)
    loss: th.Tensor  #: mean_t rho^t mean_b(alpha log pi(a_t) - Q_t / S_q)


def _q_term(
    world_model: WorldModel,
    latents: th.Tensor,
    scale: RunningScale,
    rho: float,
    entropy_coef: float,
    eps: th.Tensor | None,
) -> _QTerm:
    """TD-MPC2's policy objective, shared by every variant; updates ``S_q`` from Q at t = 0 before scaling."""
    out = world_model.policy(latents, eps)
    q = world_model.q_value(latents, out.action, "avg", detach_params=True)
    scale.update(q[0])
    q = scale(q)
    weights = horizon_weights(rho, latents.shape[0], q)
    loss = (weights * (entropy_coef * out.log_prob - q).mean(dim=(1, 2))).mean()
    return _QTerm(out, q, weights, loss)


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
    """The constrained policy objective (TD-M(PC)^2, Eq. 10), exactly as the reference code (``residual``).

    ``q_loss = mean_t rho^t mean_b(alpha log pi(a_t) - Q_t / S_q)`` and
    ``prior_loss = -mean_t rho^t mean_b(log mu_t(a_t) / S_q)`` (0 unless ``S_q > scale_threshold``);
    the total is ``q_loss + prior_coef * d / 61 * prior_loss``. Q's parameters get no gradient; the
    running scale ``S_q`` is updated in place from Q at t = 0 before scaling.

    :param latents: detached rollout latents, (H, B, latent_dim)
    :param plan_mean: stored planner means, (H, B, action_dim)
    :param plan_std: stored planner stds, (H, B, action_dim)
    :param eps: fixed policy noise (for tests)
    """
    action_dim = plan_mean.shape[-1]
    term = _q_term(world_model, latents, scale, rho, entropy_coef, eps)
    prior_active = scale.value > scale_threshold
    log_mu = prior_log_likelihood(term.policy.action, plan_mean, plan_std, min_std, world_model.log_prob_convention)
    prior_loss = -(term.weights * (log_mu / scale.value).mean(dim=(1, 2))).mean()
    prior_loss = th.where(prior_active, prior_loss, th.zeros_like(prior_loss))
    total = term.loss + prior_coef * (action_dim / D_MAX) * prior_loss
    return PolicyLoss(total, term.loss, prior_loss, prior_active, term.policy.log_prob.mean(), scale.value.clone())


def tdmpc2_policy_loss(
    world_model: WorldModel,
    latents: th.Tensor,
    scale: RunningScale,
    rho: float = 0.5,
    entropy_coef: float = 1e-4,
    eps: th.Tensor | None = None,
) -> PolicyLoss:
    """TD-MPC2's policy objective alone (reference ``sac``): ``mean_t rho^t mean_b(alpha log pi(a_t) - Q_t / S_q)``."""
    term = _q_term(world_model, latents, scale, rho, entropy_coef, eps)
    zero = th.zeros_like(term.loss)
    return PolicyLoss(
        term.loss,
        term.loss,
        zero,
        th.zeros((), dtype=th.bool, device=zero.device),
        term.policy.log_prob.mean(),
        scale.value.clone(),
    )


def behaviour_cloning_policy_loss(
    world_model: WorldModel,
    latents: th.Tensor,
    targets: th.Tensor,
    scale: RunningScale,
    rho: float = 0.5,
    entropy_coef: float = 1e-4,
    prior_coef: float = 1.0,
    eps: th.Tensor | None = None,
) -> PolicyLoss:
    """TDMPC-BC (reference ``bc_sac``; with the planner means as targets, TDMPC-BC-mean of the paper's Fig. 4a).

    ``q_loss + prior_coef * mean_t rho^t mean_b ||pi(z_t) - target_t||^2`` with pi's reparameterised
    sample: no ``d / 61`` factor, no threshold, not divided by ``S_q``.

    :param targets: the stored actions a_t or the stored planner means mu_t, (H, B, action_dim)
    """
    term = _q_term(world_model, latents, scale, rho, entropy_coef, eps)
    squared_error = (term.policy.action - targets).pow(2).sum(-1).mean(-1)  # (H,)
    prior_loss = (term.weights * squared_error).mean()
    total = term.loss + prior_coef * prior_loss
    return PolicyLoss(
        total,
        term.loss,
        prior_loss,
        th.ones((), dtype=th.bool, device=total.device),
        term.policy.log_prob.mean(),
        scale.value.clone(),
    )


#: The reference's bounds of the log-likelihood in the BC objective.
BC_LOG_LIKELIHOOD_MIN = -50_000.0


def likelihood_policy_loss(
    world_model: WorldModel,
    latents: th.Tensor,
    plan_mean: th.Tensor,
    plan_std: th.Tensor,
    scale: RunningScale,
    log_prob_scale: RunningScale | None = None,
    rho: float = 0.5,
    min_std: float = 0.05,
    eps: th.Tensor | None = None,
) -> PolicyLoss:
    """Behaviour cloning of the planner, beta = infinity (reference ``bc``).

    ``-mean_t rho^t mean_b(clamp(log mu_t(pi(z_t)), -50000, 0) / S_q)``, no threshold and no Q term
    (``S_q`` is still updated from Q at t = 0, as the reference does). ``log_prob_scale``, if given, is
    updated from the clamped log-likelihood at t = 0 as the reference's second running scale (which
    it never divides by); it is reported, not used.
    """
    term = _q_term(world_model, latents, scale, rho, 0.0, eps)
    log_mu = prior_log_likelihood(term.policy.action, plan_mean, plan_std, min_std, world_model.log_prob_convention)
    log_mu = log_mu.clamp(BC_LOG_LIKELIHOOD_MIN, 0.0)
    stats = {}
    if log_prob_scale is not None:
        log_prob_scale.update(log_mu[0])
        stats["log_prob_scale"] = log_prob_scale.value.clone()
    total = -(term.weights * (log_mu / scale.value).mean(dim=(1, 2))).mean()
    return PolicyLoss(
        total,
        th.zeros_like(total),
        total.detach(),
        th.ones((), dtype=th.bool, device=total.device),
        term.policy.log_prob.mean(),
        scale.value.clone(),
        stats,
    )


#: The reference's clamp of the AWAC weights exp(advantage / lambda).
AWAC_WEIGHT_MIN, AWAC_WEIGHT_MAX = 0.1, 10.0


def awac_policy_loss(
    world_model: WorldModel,
    latents: th.Tensor,
    actions: th.Tensor,
    scale: RunningScale,
    rho: float = 0.5,
    awac_lambda: float = 1.0 / 3.0,
    eps: th.Tensor | None = None,
) -> PolicyLoss:
    """AWAC-MPC (reference ``awac``): advantage-weighted log-likelihood of the stored actions.

    ``w = clamp(exp((Q(z, pi(z)) - Q(z, a)) / lambda), 0.1, 10)`` with both Q's averaged over two random
    heads, divided by ``S_q`` and detached; the loss is ``-mean_t rho^t mean_b(w * log pi(a_t | z_t))``
    with the reference's ``log_pi_action`` (:meth:`WorldModel.raw_log_likelihood`).
    """
    term = _q_term(world_model, latents, scale, rho, 0.0, eps)
    with th.no_grad():
        q_data = scale(world_model.q_value(latents, actions, "avg", detach_params=True))
        weight = th.exp((term.q - q_data) / awac_lambda).clamp(AWAC_WEIGHT_MIN, AWAC_WEIGHT_MAX)
    log_likelihood = world_model.raw_log_likelihood(latents, actions)
    total = (term.weights * (-weight * log_likelihood).mean(dim=(1, 2))).mean()
    zero = th.zeros_like(total)
    return PolicyLoss(
        total,
        zero,
        zero,
        th.zeros((), dtype=th.bool, device=total.device),
        term.policy.log_prob.mean(),
        scale.value.clone(),
        {"awac_weight": weight.mean()},
    )


#: The policy objectives by name, and the reference config's ``actor_mode`` name of each.
POLICY_OBJECTIVES: dict[str, str | None] = {
    "tdmpcpc2": "residual",
    "tdmpc2": "sac",
    "tdmpc_bc": "bc_sac",
    "tdmpc_bc_mean": None,  # the paper's Fig. 4a; not in the reference code
    "bc": "bc",
    "awac": "awac",
}


def resolve_policy_objective(name: str) -> str:
    """The canonical objective name for ``name`` (also accepts the reference's ``actor_mode`` names)."""
    if name in POLICY_OBJECTIVES:
        return name
    by_reference = {ref: ours for ours, ref in POLICY_OBJECTIVES.items() if ref is not None}
    if name in by_reference:
        return by_reference[name]
    choices = ", ".join(f"{k!r}" + (f" (reference {v!r})" if v else "") for k, v in POLICY_OBJECTIVES.items())
    raise ValueError(f"Unknown policy_objective {name!r}; choose one of {choices}.")
