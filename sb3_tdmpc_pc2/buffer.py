"""Replay buffer of sub-trajectories that also stores the planner's Gaussian with every transition."""

from __future__ import annotations

import math
from typing import Any, NamedTuple, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer, ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize

#: sigma stored for random (seed-phase) actions: exp(log_std_max) = e^2.
RANDOM_ACTION_STD = math.exp(2.0)


class TrajectorySamples(NamedTuple):
    """A batch of ``B`` windows of ``horizon + 1`` consecutive steps, time-major."""

    observations: th.Tensor  #: (H + 1, B, obs_dim): s_t .. s_{t+H}
    actions: th.Tensor  #: (H, B, action_dim): a_t .. a_{t+H-1}, scaled to [-1, 1]
    rewards: th.Tensor  #: (H, B, 1)
    terminated: th.Tensor  #: (H, B, 1): 1 where the step ended in a true termination (never bootstrap)
    plan_mean: th.Tensor  #: (H, B, action_dim): the planner's mean mu_t when a_t was taken
    plan_std: th.Tensor  #: (H, B, action_dim): the planner's std sigma_t


class PlannerReplayBuffer(ReplayBuffer):
    """Per-env storage of observations, actions, rewards, termination and time-limit flags and the
    planner's (mean, std), sampled as windows of ``horizon + 1`` consecutive steps.

    Each observation is stored once: ``s_{t+1}`` is the next row, except at an episode's last step,
    whose final observation (from ``infos[i]["terminal_observation"]`` via ``next_obs``) is kept in a
    small side table. Storage is float32.

    A window never crosses an episode end (it may end on one) nor the write pointer, and is taken
    within one env's stream, so ``n_envs > 1`` works as for one env. Episodes shorter than
    ``horizon`` transitions yield no window: their steps are stored but never sampled, and sampling
    uses the valid windows of the other episodes (it raises a ``ValueError`` only when there is none).

    With ``episodic=True`` (default) a true termination does not bootstrap (``terminated = 1``), a
    time-limit truncation does; ``episodic=False`` marks nothing as terminated, i.e. bootstraps
    through terminations as the reference code and the paper's runs did.

    With ``finished_episodes_only=True`` only windows of finished episodes are sampled: an env's running
    episode joins the sample when it ends, as in the reference code, whose buffer receives whole episodes.

    :param buffer_size: maximum number of transitions (over all envs)
    :param observation_space: a flat ``Box`` observation space
    :param action_space: a ``Box`` action space
    :param device: device of the sampled tensors
    :param n_envs: number of parallel environments
    :param horizon: planning horizon ``H``; windows hold ``H + 1`` observations
    :param episodic: whether true terminations stop bootstrapping
    :param finished_episodes_only: sample only from episodes that have ended (the reference's buffer)
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    timeouts: np.ndarray
    plan_mean: np.ndarray
    plan_std: np.ndarray

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        horizon: int = 3,
        episodic: bool = True,
        finished_episodes_only: bool = False,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
    ) -> None:
        if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
            raise TypeError(
                f"PlannerReplayBuffer needs a flat Box observation space, got {observation_space}. "
                "Wrap the env in gymnasium.wrappers.FlattenObservation."
            )
        if not isinstance(action_space, spaces.Box):
            raise TypeError(f"PlannerReplayBuffer needs a Box action space, got {action_space}.")
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}.")
        # BaseBuffer only: ReplayBuffer.__init__ would also allocate a second copy of every observation.
        BaseBuffer.__init__(self, buffer_size, observation_space, action_space, device, n_envs=n_envs)
        self.buffer_size = max(buffer_size // n_envs, horizon + 1)
        self.horizon = horizon
        self.episodic = episodic
        self.finished_episodes_only = finished_episodes_only
        self.optimize_memory_usage = False
        self.handle_timeout_termination = handle_timeout_termination
        rows, obs_dim = (self.buffer_size, n_envs), observation_space.shape[0]
        self.observations = np.zeros((*rows, obs_dim), dtype=np.float32)
        self.actions = np.zeros((*rows, self.action_dim), dtype=np.float32)
        self.plan_mean = np.zeros((*rows, self.action_dim), dtype=np.float32)
        self.plan_std = np.zeros((*rows, self.action_dim), dtype=np.float32)
        self.rewards = np.zeros(rows, dtype=np.float32)
        self.dones = np.zeros(rows, dtype=bool)
        self.timeouts = np.zeros(rows, dtype=bool)
        #: final observation of the episode that ended at (row, env)
        self.final_observations: dict[tuple[int, int], np.ndarray] = {}
        self._reset_episode_ends()

    def _reset_episode_ends(self) -> None:
        #: rows written since the buffer was created or reset, and, per env, that count when its last episode ended
        self.rows_written = 0
        self.episode_end_rows = [0] * self.n_envs

    @property
    def nbytes(self) -> int:
        """Bytes held by the arrays (the side table of final observations is small and left out)."""
        arrays = (
            self.observations,
            self.actions,
            self.plan_mean,
            self.plan_std,
            self.rewards,
            self.dones,
            self.timeouts,
        )
        return sum(a.nbytes for a in arrays)

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
        plan_mean: np.ndarray | None = None,
        plan_std: np.ndarray | None = None,
    ) -> None:
        """Store one step of every env.

        ``plan_mean``/``plan_std`` are the planner's Gaussian for ``action``; when omitted (actions not
        from the planner) they default to ``mean = action`` and ``std = e^2``, the convention for random actions.
        """
        obs = np.asarray(obs, dtype=np.float32).reshape(self.n_envs, -1)
        next_obs = np.asarray(next_obs, dtype=np.float32).reshape(self.n_envs, -1)
        action = np.asarray(action, dtype=np.float32).reshape(self.n_envs, self.action_dim)
        reward = np.asarray(reward, dtype=np.float32).reshape(self.n_envs)
        done = np.asarray(done, dtype=bool).reshape(self.n_envs)
        plan_mean = action if plan_mean is None else np.asarray(plan_mean, dtype=np.float32).reshape(action.shape)
        plan_std = (
            np.full_like(action, RANDOM_ACTION_STD)
            if plan_std is None
            else np.asarray(plan_std, dtype=np.float32).reshape(action.shape)
        )
        for name, value in (("observation", obs), ("next observation", next_obs), ("reward", reward)):
            if not np.all(np.isfinite(value)):
                raise ValueError(
                    f"Non-finite {name} (NaN or inf) reached the replay buffer: {value}. Find where the env "
                    "produces it, or wrap the env in stable_baselines3.common.vec_env.VecCheckNan "
                    "to stop at the source."
                )
        for name, array in (("action", action), ("planner mean", plan_mean), ("planner std", plan_std)):
            if not np.all(np.isfinite(array)):
                raise ValueError(f"Non-finite {name} reached the replay buffer: {array}; the model has diverged.")

        pos = self.pos
        for env in range(self.n_envs):
            self.final_observations.pop((pos, env), None)
        self.observations[pos] = obs
        self.actions[pos] = action
        self.plan_mean[pos] = plan_mean
        self.plan_std[pos] = plan_std
        self.rewards[pos] = reward
        self.dones[pos] = done
        if self.handle_timeout_termination:
            self.timeouts[pos] = [info.get("TimeLimit.truncated", False) for info in infos]
        self.rows_written = getattr(self, "rows_written", 0) + 1
        for done_env in np.flatnonzero(done):
            self.final_observations[(pos, int(done_env))] = next_obs[done_env].copy()
            if hasattr(self, "episode_end_rows"):
                self.episode_end_rows[int(done_env)] = self.rows_written
        self.pos += 1
        if self.pos == self.buffer_size:
            self.full = True
            self.pos = 0

    def reset(self) -> None:
        super().reset()
        self.final_observations.clear()
        self._reset_episode_ends()

    def sampleable_size(self) -> int:
        """Rows per env that windows may be drawn from: every stored row, or with ``finished_episodes_only``
        those of finished episodes (the mean over envs)."""
        n_stored = self.size()
        if not getattr(self, "finished_episodes_only", False):
            return n_stored
        finished = np.asarray(self.episode_end_rows) - (self.rows_written - n_stored)
        return int(np.clip(finished, 0, n_stored).mean())

    def _valid_starts(self, age: np.ndarray, env: np.ndarray) -> np.ndarray:
        """Whether a window starting at chronological position ``age`` (0 = oldest stored step) is valid."""
        n_stored, horizon = self.size(), self.horizon
        start = self.pos if self.full else 0
        steps = (start + age[:, None] + np.arange(horizon)) % self.buffer_size
        # All H transitions stored, and s_{t+H} stored too unless the last transition ends the episode.
        ends_episode = self.dones[steps[:, -1], env]
        valid = (age + horizon <= n_stored) & ((age + horizon < n_stored) | ends_episode)
        if horizon > 1:
            valid &= ~self.dones[steps[:, :-1], env[:, None]].any(axis=1)
        if getattr(self, "finished_episodes_only", False):
            # the stored rows of finished episodes, per env: those up to its last episode end
            oldest = self.rows_written - n_stored
            finished = np.asarray(self.episode_end_rows)[env] - oldest
            valid &= age + horizon <= finished
        return valid

    def _sample_starts(self, batch_size: int) -> tuple[np.ndarray, np.ndarray]:
        n_stored = self.size()
        # Rejection sampling is exact (uniform over valid windows) and cheap while most windows are valid.
        ages, envs = [], []
        found = 0
        for _ in range(20):
            age = np.random.randint(0, max(n_stored, 1), size=2 * batch_size)
            env = np.random.randint(0, self.n_envs, size=2 * batch_size)
            valid = self._valid_starts(age, env)
            ages.append(age[valid])
            envs.append(env[valid])
            found += int(valid.sum())
            if found >= batch_size:
                return np.concatenate(ages)[:batch_size], np.concatenate(envs)[:batch_size]
        # Few valid windows (very short episodes): enumerate them all.
        age, env = np.meshgrid(np.arange(n_stored), np.arange(self.n_envs), indexing="ij")
        age, env = age.ravel(), env.ravel()
        valid = self._valid_starts(age, env)
        if not valid.any():
            raise ValueError(
                f"The replay buffer holds no window of horizon + 1 = {self.horizon + 1} consecutive steps of one "
                f"episode ({n_stored} steps stored per env). Episodes must have at least horizon = {self.horizon} "
                "transitions: collect more data, lower `horizon`, or use longer episodes."
            )
        choice = np.random.choice(np.flatnonzero(valid), size=batch_size)
        return age[choice], env[choice]

    # Windows of horizon + 1 steps (TrajectorySamples), not SB3's single transitions (ReplayBufferSamples).
    def sample(self, batch_size: int, env: VecNormalize | None = None) -> TrajectorySamples:  # type: ignore[override]
        """Sample ``batch_size`` windows uniformly among the valid ones (see the class docstring)."""
        age, env_idx = self._sample_starts(batch_size)
        return self._get_samples(age, env_idx, env)

    def _get_samples(  # type: ignore[override]  # windows by (age, env), not SB3's transitions by index
        self, age: np.ndarray, env_idx: np.ndarray, env: VecNormalize | None = None
    ) -> TrajectorySamples:
        horizon = self.horizon
        start = self.pos if self.full else 0
        steps = (start + age[None, :] + np.arange(horizon + 1)[:, None]) % self.buffer_size  # (H + 1, B)
        obs = self.observations[steps, env_idx]  # (H + 1, B, obs_dim), a copy
        last = steps[horizon - 1]
        for b in np.flatnonzero(self.dones[last, env_idx]):
            obs[horizon, b] = self.final_observations[(int(last[b]), int(env_idx[b]))]
        steps = steps[:-1]
        rewards = self.rewards[steps, env_idx]
        terminated = np.zeros_like(rewards)
        if self.episodic:
            terminated = (self.dones[steps, env_idx] & ~self.timeouts[steps, env_idx]).astype(np.float32)
        if env is not None:
            obs = cast(np.ndarray, env.normalize_obs(obs)).astype(np.float32)  # an array in, an array out
            rewards = env.normalize_reward(rewards).astype(np.float32)
        return TrajectorySamples(
            observations=self.to_torch(obs, copy=False),
            actions=self.to_torch(self.actions[steps, env_idx], copy=False),
            rewards=self.to_torch(rewards[..., None], copy=False),
            terminated=self.to_torch(terminated[..., None], copy=False),
            plan_mean=self.to_torch(self.plan_mean[steps, env_idx], copy=False),
            plan_std=self.to_torch(self.plan_std[steps, env_idx], copy=False),
        )
