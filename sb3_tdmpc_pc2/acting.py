"""How the training rollout acts: the planner for every env, or pi for the envs whose episode was drawn for
the nominal policy (``nominal_policy_prob``), each planning env keeping its own warm start.

:class:`RolloutActingMixin` holds :meth:`~RolloutActingMixin._act`, which
:meth:`TDMPCPC2._sample_action <sb3_tdmpc_pc2.algorithm.TDMPCPC2._sample_action>` calls after the seed phase;
what it returns (the action, and the behaviour Gaussian's mean and std) is what the replay buffer stores.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_tdmpc_pc2.buffer import TrajectorySamples
from sb3_tdmpc_pc2.policy import Act, TDMPCPolicy


class PackMember(Protocol):
    """A model's handle on the pack it is a seed of: its rollout plans and updates run with the other seeds'."""

    def plan(self, obs: th.Tensor, warm_start: th.Tensor, keep: th.Tensor) -> Act: ...

    def update(self, data: TrajectorySamples) -> dict[str, th.Tensor]: ...


class RolloutActingMixin:
    """The rollout's decision of :class:`~sb3_tdmpc_pc2.algorithm.TDMPCPC2`, over the rollout state it keeps."""

    policy: TDMPCPolicy
    action_space: spaces.Box
    device: th.device
    n_envs: int
    nominal_policy_prob: float
    _warm_start: th.Tensor | None
    _episode_starts_rollout: np.ndarray
    _pi_episodes: np.ndarray
    _plan_std_log: list[float]
    _pi_collected_log: list[float]
    _pack_member: PackMember | None  #: set when the model is a seed of a pack (:mod:`sb3_tdmpc_pc2.lockstep`)

    def _act(self, obs: th.Tensor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The training rollout's (action, behaviour mean, behaviour std): planned, or pi's for the envs
        whose episode was drawn for the nominal policy (``nominal_policy_prob``)."""
        starts = self._episode_starts_rollout
        if self.nominal_policy_prob == 0:  # every env plans: one call, no per-env bookkeeping
            if self._pack_member is not None:  # one seed of a pack: the plan runs with the other seeds'
                obs = obs.float()
                warm_start, keep = self.policy.plan_inputs(obs, self._warm_start, starts)
                keep = th.ones_like(warm_start[:, :1, :1]) if keep is None else keep
                decision = self._pack_member.plan(obs, warm_start, keep)
            else:
                decision = self.policy.act(obs, self._warm_start, starts, deterministic=False)
            self._warm_start = decision.warm_start
            scaled, mean, std = (value.cpu().numpy() for value in decision[:3])
            self._pi_collected_log.append(0.0)
            self._plan_std_log.append(float(std.mean()))
            return scaled, mean, std
        if starts.any():
            draw = np.random.random_sample(self.n_envs) < self.nominal_policy_prob
            self._pi_episodes = np.where(starts, draw, self._pi_episodes)
        by_pi = self._pi_episodes
        self._pi_collected_log.append(float(by_pi.mean()))
        scaled = np.empty((self.n_envs, *self.action_space.shape), dtype=np.float32)
        mean, std = np.empty_like(scaled), np.empty_like(scaled)
        if by_pi.any():
            decision = self.policy.act(obs[th.as_tensor(by_pi)], deterministic=False, use_planner=False)
            for out, value in zip((scaled, mean, std), decision[:3], strict=True):
                out[by_pi] = value.cpu().numpy()
        if not by_pi.all():
            planned = ~by_pi
            if planned.all():
                decision = self.policy.act(obs, self._warm_start, starts, deterministic=False)
                self._warm_start = decision.warm_start
            else:  # the planning envs only, each keeping its own warm start
                rows = th.as_tensor(planned)
                warm = None if self._warm_start is None else self._warm_start[rows]
                decision = self.policy.act(obs[rows], warm, starts[planned], deterministic=False)
                if self._warm_start is None or self._warm_start.shape[0] != self.n_envs:
                    self._warm_start = th.zeros(self.n_envs, *decision.warm_start.shape[1:], device=self.device)
                self._warm_start[rows] = decision.warm_start
            for out, value in zip((scaled, mean, std), decision[:3], strict=True):
                out[planned] = value.cpu().numpy()
            self._plan_std_log.append(float(std[planned].mean()))
        return scaled, mean, std
