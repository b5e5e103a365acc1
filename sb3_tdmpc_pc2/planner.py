"""MPPI planning in the latent space of a :class:`~sb3_tdmpc_pc2.world_model.WorldModel`.

:func:`plan` is a pure function of the world model, the latent start states and the warm-start mean,
batched over environments and samples: one network call per horizon step for every sample of every
environment, and no host synchronisation inside the loop (elite choice is sampled on the device).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import torch as th

from sb3_tdmpc_pc2.world_model import RolloutWeights, WorldModel


@dataclass(frozen=True)
class PlannerConfig:
    """MPPI settings (TD-MPC2 defaults; ``iterations`` is 6, or 8 when ``action_dim >= 20``)."""

    horizon: int = 3
    iterations: int = 6
    num_samples: int = 512
    num_elites: int = 64
    num_pi_trajs: int = 24
    temperature: float = 0.5
    min_std: float = 0.05
    max_std: float = 2.0
    discount: float = 0.99

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}.")
        if self.iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {self.iterations}.")
        if not 0 <= self.num_pi_trajs < self.num_samples:
            raise ValueError(
                f"num_pi_trajs must be in [0, num_samples); got num_pi_trajs={self.num_pi_trajs}, "
                f"num_samples={self.num_samples}."
            )
        if not 1 <= self.num_elites <= self.num_samples:
            raise ValueError(
                f"num_elites must be in [1, num_samples]; got num_elites={self.num_elites}, "
                f"num_samples={self.num_samples}."
            )
        if not 0 < self.min_std <= self.max_std:
            raise ValueError(f"Need 0 < min_std <= max_std, got min_std={self.min_std}, max_std={self.max_std}.")
        if self.temperature <= 0:
            raise ValueError(f"temperature must be positive, got {self.temperature}.")
        if not 0 <= self.discount <= 1:
            raise ValueError(f"discount must be in [0, 1], got {self.discount}.")


class PlanResult(NamedTuple):
    """What one planning step returns, per environment."""

    action: th.Tensor  #: mu_plan, first action of the chosen elite trajectory, (n_envs, action_dim)
    std: th.Tensor  #: sigma_plan, the planner's std of the first step, (n_envs, action_dim)
    mean: th.Tensor  #: final MPPI mean over the horizon (next warm start), (n_envs, horizon, action_dim)


def estimate_value(world_model: WorldModel, z: th.Tensor, actions: th.Tensor, discount: float) -> th.Tensor:
    """Value of action sequences from shared start latents.

    ``sum_t discount^t R(z_t, a_t) + discount^H Q_avg(z_H, pi(z_H))``, computed plainly.

    :param z: start latents, (n_envs, latent_dim)
    :param actions: time-major, (horizon, n_envs, n_samples, action_dim)
    :return: values, (n_envs, n_samples)
    """
    horizon, n_envs, n_samples, _ = actions.shape
    z_t = z.unsqueeze(1).expand(n_envs, n_samples, z.shape[-1])
    value = th.zeros(n_envs, n_samples, 1, device=z.device, dtype=z.dtype)
    weight = 1.0
    for t in range(horizon):
        a_t = actions[t]
        value = value + weight * world_model.reward_value(z_t, a_t)
        z_t = world_model.next(z_t, a_t)
        weight *= discount
    terminal_action = world_model.policy(z_t).action
    value = value + weight * world_model.q_value(z_t, terminal_action, "avg")
    return value.squeeze(-1)


def estimate_value_fast(
    world_model: WorldModel,
    z: th.Tensor,
    actions: th.Tensor,
    discount: float,
    weights: RolloutWeights,
    projected: th.Tensor,
) -> th.Tensor:
    """:func:`estimate_value` with the shared start state's first-layer half precomputed (``projected``,
    from :meth:`WorldModel.project_latent`, (n_envs, 2 * mlp_dim)) and dynamics and reward sharing one
    matmul per step. Same values, same random draws."""
    horizon = actions.shape[0]
    z_t = z.unsqueeze(1)
    # Accumulated from the first reward (0 + 1 * r_0 is r_0 exactly) rather than in place on zeros: a tensor made
    # here would not carry the seed dimension of a packed plan (vmap), and vmap refuses to add a batched value to it.
    value = th.empty(0)
    weight = 1.0
    for t in range(horizon):
        z_t, reward = world_model.rollout_step(z_t, actions[t], weights, projected.unsqueeze(1) if t == 0 else None)
        value = reward if t == 0 else value.add_(reward, alpha=weight)
        weight *= discount
    terminal_action = world_model.policy(z_t).action
    value.add_(world_model.q_value(z_t, terminal_action, "avg"), alpha=weight)
    return value.squeeze(-1)


def policy_trajectories(world_model: WorldModel, z: th.Tensor, num_trajs: int, horizon: int) -> th.Tensor:
    """Action sequences proposed by rolling the policy prior through the dynamics, (H, n_envs, num_trajs, A)."""
    z_t = z.unsqueeze(1).expand(z.shape[0], num_trajs, z.shape[-1])
    actions = []
    for t in range(horizon):
        actions.append(world_model.policy(z_t).action)
        if t < horizon - 1:
            z_t = world_model.next(z_t, actions[-1])
    return th.stack(actions)


@th.no_grad()
def plan(
    world_model: WorldModel,
    z: th.Tensor,
    warm_start: th.Tensor,
    config: PlannerConfig,
    value_fn: Callable[..., th.Tensor] = estimate_value_fast,
) -> PlanResult:
    """One receding-horizon MPPI step.

    :param world_model: the world model (used in evaluation mode by the caller)
    :param z: latent states, (n_envs, latent_dim)
    :param warm_start: the previous step's MPPI mean, (n_envs, horizon, action_dim); zeros at an
        episode start. It is shifted one step (last slot zero) to initialise the mean.
    :param config: planner settings
    :param value_fn: :func:`estimate_value_fast` or a compiled version of it
    """
    n_envs, horizon, action_dim = warm_start.shape
    num_samples, num_elites, num_pi = config.num_samples, config.num_elites, config.num_pi_trajs
    # Time-major samples, (H, n_envs, num_samples, A): each step's actions are contiguous.
    pi_actions = policy_trajectories(world_model, z, num_pi, horizon) if num_pi > 0 else None
    # The warm start shifted one step, last slot zero (out of place, so that a packed plan can vmap it).
    shifted = warm_start.transpose(0, 1)
    mean = th.cat([shifted[1:], th.zeros_like(shifted[:1])])
    std = th.full_like(mean, config.max_std)
    rollout = world_model.rollout_weights()
    projected = world_model.project_latent(z, rollout)

    for _ in range(config.iterations):
        noise = th.randn(horizon, n_envs, num_samples - num_pi, action_dim, device=z.device, dtype=z.dtype)
        sampled = th.addcmul(mean.unsqueeze(2), std.unsqueeze(2), noise).clamp(-1.0, 1.0)
        # A new tensor rather than out= into a slice: torch.compile cannot trace a non-contiguous out=.
        actions = sampled if pi_actions is None else th.cat([pi_actions, sampled], dim=2)
        value = value_fn(world_model, z, actions, config.discount, rollout, projected).nan_to_num_(0.0)
        elite_value, elite_index = value.topk(num_elites, dim=1)  # (n_envs, num_elites)
        elite_actions = actions.gather(2, elite_index[None, :, :, None].expand(horizon, -1, -1, action_dim))
        score = th.exp(config.temperature * (elite_value - elite_value.max(1, keepdim=True).values))
        score = score / score.sum(1, keepdim=True)
        weights = (score / (score.sum(1, keepdim=True) + 1e-9))[None, :, :, None]
        mean = (weights * elite_actions).sum(2)
        std = (weights * (elite_actions - mean.unsqueeze(2)).pow(2)).sum(2).sqrt().clamp(config.min_std, config.max_std)

    # Sample one elite in proportion to its score (Gumbel-max: stays on the device).
    gumbel = -th.log(-th.log(th.rand_like(score).clamp(1e-20, 1.0)))
    choice = (score.log() + gumbel).argmax(1)
    chosen_first = elite_actions[0, th.arange(n_envs, device=z.device), choice]
    return PlanResult(chosen_first, std[0], mean.transpose(0, 1).contiguous())
