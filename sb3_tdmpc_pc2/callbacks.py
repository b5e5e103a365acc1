"""Callbacks that measure what TD-M(PC)^2 is about: the value bias of the nominal policy."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_tdmpc_pc2.evaluation import check_protocol, protocol
from sb3_tdmpc_pc2.math import two_hot_inv

if TYPE_CHECKING:
    from sb3_tdmpc_pc2.algorithm import TDMPCPC2


class ValueBiasCallback(BaseCallback):
    """Every ``eval_freq`` steps, the nominal policy pi's value estimate against its true return.

    From ``n_eval_episodes`` fresh initial states ``s_0``, logs (the paper's Figure 1):

    * ``eval/q_estimate``: the mean of ``Q(h(s_0), pi(h(s_0)))``, averaged over *all* Q heads (so
      the estimate is deterministic; training averages two random heads, whose mean is the same);
    * ``eval/mc_return``: the mean discounted return ``sum_t gamma^t r_t`` of pi's episodes from
      ``s_0`` (deterministic mean action, no planner);
    * ``eval/value_bias_pct``: ``100 * (q_estimate - mc_return) / |mc_return|``;
    * ``eval/mean_reward_pi``: the mean undiscounted return of those episodes;
    * ``eval/mean_reward`` (only with ``n_planner_episodes > 0``): the planner's mean return, so
      that pi and the planner can be compared without rl-zoo3's ``EvalCallback``.

    Usable in any ``learn`` call and from rl-zoo3's YAML ``callback`` key (the eval env is then
    made from the training env's ID).

    :param eval_env: an env or env ID to evaluate on; ``None``: a fresh env of the training env's ID
    :param eval_freq: evaluate every ``eval_freq`` calls of the callback (env steps per env)
    :param n_eval_episodes: K, the episodes of pi per evaluation
    :param gamma: discount of the Monte-Carlo return; ``None``: the model's ``gamma``
    :param n_planner_episodes: also evaluate the planner on this many episodes (0: off)
    :param protocol: the planner's evaluation protocol (:mod:`sb3_tdmpc_pc2.evaluation`): ``"paper"`` (fresh MPPI
        noise at each decision, as the published curves) or ``"fixed"`` (``predict(deterministic=True)``)
    :param log_path: if given, the evaluations are appended to ``log_path/value_bias.npz``
    :param seed: seed of the eval env's first reset (later resets continue its RNG)
    :param verbose: 1 prints each evaluation
    """

    def __init__(
        self,
        eval_env: gym.Env | str | None = None,
        eval_freq: int = 10_000,
        n_eval_episodes: int = 5,
        gamma: float | None = None,
        n_planner_episodes: int = 0,
        protocol: str = "paper",
        log_path: str | None = None,
        seed: int | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        self.eval_env = gym.make(eval_env) if isinstance(eval_env, str) else eval_env
        self.eval_freq, self.n_eval_episodes, self.gamma = eval_freq, n_eval_episodes, gamma
        self.n_planner_episodes, self.log_path, self.seed = n_planner_episodes, log_path, seed
        self.protocol = check_protocol(protocol)
        self.history: dict[str, list[float]] = {}
        self._seeded = False

    def _init_callback(self) -> None:
        if not hasattr(self.model.policy, "world_model"):
            raise TypeError(f"ValueBiasCallback needs a TDMPCPC2/TDMPC2 model, got {type(self.model).__name__}.")
        if self.eval_env is None:
            spec = self.training_env.get_attr("spec", indices=0)[0]
            if spec is None:
                raise ValueError("Pass `eval_env`: the training env has no registered ID to make one from.")
            self.eval_env = gym.make(spec.id)

    def _on_step(self) -> bool:
        if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
            self.evaluate()
        return True

    def _obs(self, obs: np.ndarray) -> th.Tensor:
        vec_normalize = self.model.get_vec_normalize_env()
        normalized = obs if vec_normalize is None else vec_normalize.normalize_obs(obs)
        return th.as_tensor(np.asarray(normalized, dtype=np.float32), device=self.model.device).reshape(1, -1)

    @th.no_grad()
    def evaluate(self) -> dict[str, float]:
        """Run the K episodes of pi, log and return the metrics (keys without the ``eval/`` prefix)."""
        assert self.eval_env is not None
        model = cast("TDMPCPC2", self.model)  # _init_callback checked that its policy has a world model
        self.num_timesteps = model.num_timesteps  # also when called directly, not from on_step
        policy = model.policy
        world_model = policy.world_model
        policy.set_training_mode(False)
        gamma = model.gamma if self.gamma is None else self.gamma
        q_estimates, mc_returns, returns = [], [], []
        for _ in range(self.n_eval_episodes):
            # Only the first reset of the callback is seeded: reseeding at each evaluation would measure pi on
            # the same n_eval_episodes initial states all run long.
            obs, _ = self.eval_env.reset(seed=None if self._seeded else self.seed)
            self._seeded = True
            z = world_model.encode(self._obs(obs))
            action = world_model.policy(z).mean_action
            q_estimates.append(two_hot_inv(world_model.q_logits(z, action), world_model.bins).mean().item())
            discounted, total, discount, done = 0.0, 0.0, 1.0, False
            while not done:
                env_action = policy.unscale_action(action.cpu().numpy()[0])
                obs, reward, terminated, truncated, _ = self.eval_env.step(env_action)
                discounted += discount * float(reward)
                total += float(reward)
                discount *= gamma
                done = terminated or truncated
                if not done:
                    action = world_model.policy(world_model.encode(self._obs(obs))).mean_action
            mc_returns.append(discounted)
            returns.append(total)
        q_estimate, mc_return = float(np.mean(q_estimates)), float(np.mean(mc_returns))
        metrics = {
            "q_estimate": q_estimate,
            "mc_return": mc_return,
            "value_bias_pct": 100.0 * (q_estimate - mc_return) / max(abs(mc_return), 1e-8),
            "mean_reward_pi": float(np.mean(returns)),
        }
        if self.n_planner_episodes > 0:
            with protocol(self.model, self.protocol):
                mean_reward, _ = evaluate_policy(
                    self.model, self.eval_env, self.n_planner_episodes, deterministic=True, warn=False
                )
            metrics["mean_reward"] = float(mean_reward)  # type: ignore[arg-type]  # a float: no return_episode_rewards
        for key, value in metrics.items():
            self.logger.record(f"eval/{key}", value)
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(self.num_timesteps)
        self._save(metrics)
        if self.verbose >= 1:
            print(f"Value bias at {self.num_timesteps} steps: " + ", ".join(f"{k}={v:.4g}" for k, v in metrics.items()))
        return metrics

    def _save(self, metrics: dict[str, Any]) -> None:
        for key, value in {"timesteps": self.num_timesteps, **metrics}.items():
            self.history.setdefault(key, []).append(value)
        if self.log_path is not None:
            os.makedirs(self.log_path, exist_ok=True)
            arrays = {k: np.array(v) for k, v in self.history.items()}
            # numpy's stub types **kwds together with savez's allow_pickle: bool; these keys are metric names
            np.savez(os.path.join(self.log_path, "value_bias.npz"), **arrays)  # type: ignore[arg-type]
