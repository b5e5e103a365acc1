"""The update of :class:`~sb3_tdmpc_pc2.algorithm.TDMPCPC2`: one world-model step, one policy step of the
selected objective and the target update, run eagerly or as one compiled graph.

:class:`UpdateMixin` holds the algorithm's update methods (``TDMPCPC2`` derives from it): which path runs
(:meth:`~UpdateMixin._use_compiled`, and when ``compile="auto"`` pays), the eager update (:meth:`~UpdateMixin._update`:
autograd, ``clip_grad_norm_`` and ``torch.optim.Adam`` one call at a time), the same update as one traceable
function (:meth:`~UpdateMixin._fused_update`, over :mod:`sb3_tdmpc_pc2.train_step`'s Adam groups), and the
arguments each policy objective of :mod:`sb3_tdmpc_pc2.losses` takes.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch as th
from gymnasium import spaces

from sb3_tdmpc_pc2.acting import PackMember
from sb3_tdmpc_pc2.buffer import PlannerReplayBuffer, TrajectorySamples
from sb3_tdmpc_pc2.compile import cache_is_warm, cxx_compiler_available, maybe_compile
from sb3_tdmpc_pc2.losses import (
    PolicyLoss,
    awac_policy_loss,
    behaviour_cloning_policy_loss,
    likelihood_policy_loss,
    policy_loss,
    tdmpc2_policy_loss,
    world_model_loss,
)
from sb3_tdmpc_pc2.planner import PlannerConfig
from sb3_tdmpc_pc2.policy import TDMPCPolicy
from sb3_tdmpc_pc2.train_step import AdamGroup, adam_groups, fused_adam_supported, gradient_step, refresh_learning_rates

#: ``compile="auto"`` (the default) compiles for a ``learn`` that plans at least this many steps (a cold compile
#: of the small CPU model takes about a minute and a half, and saves ~13 ms per step; BENCHMARKS.md) ...
AUTO_COMPILE_MIN_STEPS = 10_000
#: ... or this many, when an earlier process compiled the same configuration into Inductor's cache (seconds).
AUTO_COMPILE_MIN_STEPS_WARM = 1_000


class UpdateMixin:
    """The update methods of :class:`~sb3_tdmpc_pc2.algorithm.TDMPCPC2`, over the attributes it sets up."""

    policy: TDMPCPolicy
    replay_buffer: PlannerReplayBuffer
    planner_config: PlannerConfig
    observation_space: spaces.Box
    action_space: spaces.Box
    device: th.device
    n_envs: int
    batch_size: int
    num_timesteps: int
    learning_starts: int
    _total_timesteps: int
    _vec_normalize_env: Any
    gamma: float
    tau: float
    policy_objective: str
    rho: float
    consistency_coef: float
    reward_coef: float
    value_coef: float
    grad_clip_norm: float
    entropy_coef: float
    prior_coef: float
    scale_threshold: float
    min_std: float
    awac_lambda: float
    num_bins: int
    _pack_member: PackMember | None

    def _use_compiled(self, enabled: bool) -> None:
        """Run the plan and the update compiled (``torch.compile``, eager fallback) or eagerly.

        Compiled, the whole update (both losses, gradients, clipping, both Adam steps, the target update)
        is one graph (:mod:`sb3_tdmpc_pc2.train_step`) where the optimisers are plain Adams; otherwise
        each loss is compiled alone and autograd and ``torch.optim`` run between them.
        """
        objectives: dict[str, Callable[..., PolicyLoss]] = {
            "tdmpcpc2": policy_loss,
            "tdmpc2": tdmpc2_policy_loss,
            "tdmpc_bc": behaviour_cloning_policy_loss,
            "tdmpc_bc_mean": behaviour_cloning_policy_loss,
            "bc": likelihood_policy_loss,
            "awac": awac_policy_loss,
        }
        objective = objectives[self.policy_objective]
        self._objective = objective
        fused = enabled and all(
            fused_adam_supported(opt) for opt in (self.policy.model_optimizer, self.policy.pi_optimizer)
        )
        self._world_model_loss = maybe_compile(world_model_loss, enabled and not fused, self.device)
        self._policy_loss = maybe_compile(objective, enabled and not fused, self.device)
        self._fused_step = (
            maybe_compile(self._fused_update, True, self.device, trace_autograd=True, guard_key=self._update_guard_key)
            if fused
            else None
        )
        self._adam_groups: tuple[list[AdamGroup], list[AdamGroup]] | None = None
        self.policy.use_compiled(enabled)
        self._compiled = enabled

    def _compile_pays(self) -> bool:
        """Whether ``compile="auto"`` compiles for this ``learn``: on CPU (where it was measured faster, see
        BENCHMARKS.md), with a C++ compiler for Inductor, and enough planned steps ahead to pay the compile
        time back: :data:`AUTO_COMPILE_MIN_STEPS` on a cold cache, :data:`AUTO_COMPILE_MIN_STEPS_WARM` when
        this configuration was compiled into Inductor's cache before."""
        planned = self._total_timesteps - max(self.num_timesteps, self.learning_starts)
        needed = AUTO_COMPILE_MIN_STEPS_WARM if cache_is_warm(self._compile_signature()) else AUTO_COMPILE_MIN_STEPS
        return self.device.type == "cpu" and planned >= needed and cxx_compiler_available()

    def _compile_signature(self) -> tuple[Any, ...]:
        """What the compiled graphs depend on: shapes, sizes, settings (not the weights)."""
        return (
            type(self).__name__,
            self.observation_space.shape,
            self.action_space.shape,
            self.n_envs,
            self.batch_size,
            self.policy.size,
            self.planner_config,
            self.policy_objective,
            self.num_bins,
            str(self.device),
        )

    def _update(self, batch_size: int) -> dict[str, th.Tensor]:
        """One world-model step, one constrained policy step and the target update."""
        data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
        if self._pack_member is not None:  # one seed of a pack: the update runs with the other seeds'
            return self._pack_member.update(data)
        if self._fused_step is not None:
            model_groups, pi_groups = self._current_adam_groups()
            with th.no_grad():
                return self._fused_step(data, model_groups, pi_groups)
        world_model, policy = self.policy.world_model, self.policy

        wm = self._world_model_loss(world_model, *self._world_model_loss_args(data))
        policy.model_optimizer.zero_grad(set_to_none=True)
        wm.total.backward()
        model_params = [p for group in policy.model_optimizer.param_groups for p in group["params"]]
        grad_norm = th.nn.utils.clip_grad_norm_(model_params, self.grad_clip_norm)
        policy.model_optimizer.step()

        pi = self._policy_objective_loss(wm.latents.detach(), data, self._policy_loss)
        policy.pi_optimizer.zero_grad(set_to_none=True)
        pi.total.backward()
        pi_grad_norm = th.nn.utils.clip_grad_norm_(world_model.pi.parameters(), self.grad_clip_norm)
        policy.pi_optimizer.step()
        world_model.soft_update_target(self.tau)
        return self._update_stats(wm, grad_norm, pi, pi_grad_norm)

    def _world_model_loss_args(self, data: TrajectorySamples) -> tuple[Any, ...]:
        return (
            data.observations,
            data.actions,
            data.rewards,
            data.terminated,
            self.gamma,
            self.rho,
            self.consistency_coef,
            self.reward_coef,
            self.value_coef,
        )

    @staticmethod
    def _update_stats(wm: Any, grad_norm: th.Tensor, pi: PolicyLoss, pi_grad_norm: th.Tensor) -> dict[str, th.Tensor]:
        return {
            "consistency_loss": wm.consistency,
            "reward_loss": wm.reward,
            "value_loss": wm.value,
            "model_loss": wm.total,
            "grad_norm": grad_norm,
            "pi_loss": pi.total,
            "q_loss": pi.q_loss,
            "prior_loss": pi.prior_loss,
            "prior_active": pi.prior_active,
            "q_scale": pi.scale,
            "pi_log_prob": pi.log_prob,
            "pi_grad_norm": pi_grad_norm,
            **(pi.stats or {}),
        }

    def _current_adam_groups(self) -> tuple[list[AdamGroup], list[AdamGroup]]:
        """The optimisers' groups and state for the fused update, rebuilt when the optimisers' state was
        replaced (``load``, ``set_parameters``) and refreshed with the scheduled learning rates."""
        model_opt, pi_opt = self.policy.model_optimizer, self.policy.pi_optimizer
        groups = self._adam_groups
        if groups is None or any(
            not group_list
            or not opt.state.get(group_list[0].params[0])
            or opt.state[group_list[0].params[0]].get("exp_avg") is not group_list[0].exp_avgs[0]
            for opt, group_list in zip((model_opt, pi_opt), groups, strict=True)
        ):
            groups = self._adam_groups = (adam_groups(model_opt), adam_groups(pi_opt))
        refresh_learning_rates(model_opt, groups[0])
        refresh_learning_rates(pi_opt, groups[1])
        return groups

    def _update_guard_key(
        self, data: TrajectorySamples, model_groups: list[AdamGroup], pi_groups: list[AdamGroup]
    ) -> tuple[Any, ...]:
        """What the compiled :meth:`_fused_update` assumes besides tensor values (see ``maybe_compile``)."""
        world_model = self.policy.world_model
        hyperparameters = (
            self.gamma,
            self.rho,
            self.consistency_coef,
            self.reward_coef,
            self.value_coef,
            self.grad_clip_norm,
            self.tau,
            self.policy_objective,
            self.entropy_coef,
            self.prior_coef,
            self.scale_threshold,
            self.min_std,
            self.awac_lambda,
        )
        modes = (world_model.training, world_model.q_ensemble.training, world_model.target_q_ensemble.training)
        shapes = tuple((t.shape, t.stride(), t.dtype, t.device) for t in data)
        return (id(self.policy), id(world_model), id(model_groups), id(pi_groups), hyperparameters, modes, shapes)

    def _fused_update(
        self, data: TrajectorySamples, model_groups: list[AdamGroup], pi_groups: list[AdamGroup]
    ) -> dict[str, th.Tensor]:
        """:meth:`_update` as one traceable function: the same losses, draws and Adam arithmetic."""
        world_model = self.policy.world_model
        args = self._world_model_loss_args(data)

        def model_loss() -> tuple[th.Tensor, Any]:
            wm = world_model_loss(world_model, *args)
            return wm.total, wm

        wm, grad_norm = gradient_step(model_loss, model_groups, self.grad_clip_norm)
        latents = wm.latents.detach()

        def pi_loss() -> tuple[th.Tensor, PolicyLoss]:
            pi = self._policy_objective_loss(latents, data, self._objective)
            return pi.total, pi

        pi, pi_grad_norm = gradient_step(pi_loss, pi_groups, self.grad_clip_norm)
        world_model.soft_update_target(self.tau)
        stats = self._update_stats(wm, grad_norm, pi, pi_grad_norm)
        return {key: value.detach() for key, value in stats.items()}

    def _policy_objective_loss(
        self, latents: th.Tensor, data: TrajectorySamples, loss_fn: Callable[..., PolicyLoss] | None = None
    ) -> PolicyLoss:
        """The loss of the selected ``policy_objective`` on the detached rollout latents of ``data``, computed by
        ``loss_fn`` (default: the objective as the update runs it, compiled or not)."""
        if loss_fn is None:
            loss_fn = self._policy_loss
        world_model, scale, objective = self.policy.world_model, self.policy.scale, self.policy_objective
        if objective == "tdmpcpc2":
            return loss_fn(
                world_model,
                latents,
                data.plan_mean,
                data.plan_std,
                scale,
                rho=self.rho,
                entropy_coef=self.entropy_coef,
                prior_coef=self.prior_coef,
                scale_threshold=self.scale_threshold,
                min_std=self.min_std,
            )
        if objective == "tdmpc2":
            return loss_fn(world_model, latents, scale, rho=self.rho, entropy_coef=self.entropy_coef)
        if objective in ("tdmpc_bc", "tdmpc_bc_mean"):
            targets = data.actions if objective == "tdmpc_bc" else data.plan_mean
            return loss_fn(
                world_model,
                latents,
                targets,
                scale,
                rho=self.rho,
                entropy_coef=self.entropy_coef,
                prior_coef=self.prior_coef,
            )
        if objective == "bc":
            return loss_fn(
                world_model,
                latents,
                data.plan_mean,
                data.plan_std,
                scale,
                self.policy.log_prob_scale,
                rho=self.rho,
                min_std=self.min_std,
            )
        return loss_fn(world_model, latents, data.actions, scale, rho=self.rho, awac_lambda=self.awac_lambda)
