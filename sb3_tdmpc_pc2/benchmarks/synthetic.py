"""Synthetic stand-ins the benches build on: an env of random data, a model on it, random transitions, buffer sizes.

:class:`SyntheticEnv` has the observation and action sizes of a configuration (``OBSxACT`` on the command line,
parsed by ``_dims``) and nothing else, so that the figures are the model's alone; ``_build`` makes a ``TDMPCPC2``
on it, ``_fill`` stores random transitions with planner Gaussians in a replay buffer so that updates can run, and
:func:`buffer_bytes_per_step` sizes the replay buffer of given dims, against :data:`BUFFER_LIMIT_BYTES`.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces

from sb3_tdmpc_pc2.algorithm import TDMPCPC2
from sb3_tdmpc_pc2.buffer import PlannerReplayBuffer

#: the paper's memory figure for a 1M-step h1hand buffer
BUFFER_LIMIT_BYTES = 1.4e9


class SyntheticEnv(gym.Env):
    """Random observations of ``obs_dim`` and actions of ``action_dim``, episodes of ``episode_length`` steps."""

    def __init__(self, obs_dim: int, action_dim: int, episode_length: int = 1000) -> None:
        self.observation_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (action_dim,), np.float32)
        self.episode_length = episode_length
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._t = 0
        return self.observation_space.sample(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self._t += 1
        return self.observation_space.sample(), 0.0, False, self._t >= self.episode_length, {}


def _build(
    obs_dim: int,
    action_dim: int,
    model_size: int | None,
    device: th.device,
    batch_size: int | None,
    compile: bool = False,
    buffer_size: int = 4096,
    **kwargs: Any,
) -> TDMPCPC2:
    """A model on :class:`SyntheticEnv`; ``model_size``/``batch_size`` ``None``: left to ``kwargs`` (a preset)."""
    env = SyntheticEnv(obs_dim, action_dim)
    policy_kwargs = {**kwargs.pop("policy_kwargs", {}), "compile": compile}
    sizes = {"model_size": model_size, "batch_size": batch_size}
    kwargs.update({key: value for key, value in sizes.items() if value is not None})
    return TDMPCPC2(
        env,
        buffer_size=buffer_size,
        learning_starts=0,
        discount=0.99,
        device=device,
        seed=0,
        policy_kwargs=policy_kwargs,
        **kwargs,
    )


def _fill(buffer: PlannerReplayBuffer, steps: int, seed: int = 0) -> None:
    """Store ``steps`` random transitions (one env, episodes of 1000 steps) with planner Gaussians."""
    rng = np.random.default_rng(seed)
    obs_dim, action_dim = buffer.obs_shape[0], buffer.action_dim
    obs = rng.standard_normal((1, obs_dim), dtype=np.float32)
    for t in range(steps):
        next_obs = rng.standard_normal((1, obs_dim), dtype=np.float32)
        action = rng.uniform(-1, 1, (1, action_dim)).astype(np.float32)
        done = np.array([(t + 1) % 1000 == 0])
        infos = [{"TimeLimit.truncated": bool(done[0])}]
        buffer.add(
            obs,
            next_obs,
            action,
            rng.standard_normal(1).astype(np.float32),
            done,
            infos,
            plan_mean=np.clip(action + 0.1, -1, 1),
            plan_std=np.full_like(action, 0.5),
        )
        obs = next_obs


def buffer_bytes_per_step(obs_dim: int, action_dim: int, steps: int = 10_000) -> float:
    obs_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    act_space = spaces.Box(-1.0, 1.0, (action_dim,), np.float32)
    return PlannerReplayBuffer(steps, obs_space, act_space, device="cpu").nbytes / steps


def _dims(text: str) -> tuple[int, int]:
    obs, act = text.lower().split("x")
    return int(obs), int(act)
