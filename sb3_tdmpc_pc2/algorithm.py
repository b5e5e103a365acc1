"""``TDMPCPC2`` (TD-M(PC)^2) and ``TDMPC2`` as Stable-Baselines3 off-policy algorithms."""

from __future__ import annotations

import io
import os
import pathlib
import tempfile
import warnings
from collections.abc import Callable, Iterable
from copy import deepcopy
from typing import Any, ClassVar, TypeVar, cast

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm, maybe_make_env
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import safe_mean
from stable_baselines3.common.vec_env import VecEnv, VecTransposeImage, unwrap_vec_wrapper

from sb3_tdmpc_pc2.allocator import keep_freed_memory
from sb3_tdmpc_pc2.buffer import RANDOM_ACTION_STD, PlannerReplayBuffer, TrajectorySamples
from sb3_tdmpc_pc2.compile import cache_is_warm, cxx_compiler_available, mark_cache_warm, maybe_compile
from sb3_tdmpc_pc2.keywords import UnknownKeywordError, checks_keywords, keyword_names
from sb3_tdmpc_pc2.losses import (
    PolicyLoss,
    awac_policy_loss,
    behaviour_cloning_policy_loss,
    likelihood_policy_loss,
    policy_loss,
    resolve_policy_objective,
    tdmpc2_policy_loss,
    world_model_loss,
)
from sb3_tdmpc_pc2.math import episode_discount
from sb3_tdmpc_pc2.planner import PlannerConfig
from sb3_tdmpc_pc2.policy import TDMPCPolicy
from sb3_tdmpc_pc2.presets import accepts_preset
from sb3_tdmpc_pc2.progress import BurstProgress
from sb3_tdmpc_pc2.train_step import AdamGroup, adam_groups, fused_adam_supported, gradient_step, refresh_learning_rates

SelfTDMPCPC2 = TypeVar("SelfTDMPCPC2", bound="TDMPCPC2")

#: ``compile="auto"`` (the default) compiles for a ``learn`` that plans at least this many steps (a cold compile
#: of the small CPU model takes about a minute and a half, and saves ~13 ms per step; BENCHMARKS.md) ...
AUTO_COMPILE_MIN_STEPS = 10_000
#: ... or this many, when an earlier process compiled the same configuration into Inductor's cache (seconds).
AUTO_COMPILE_MIN_STEPS_WARM = 1_000


def _atomic_target(path: str | pathlib.Path, suffix: str) -> pathlib.Path:
    """The file SB3 would write for ``path`` (it appends ``suffix`` when the name has none)."""
    path = pathlib.Path(path)
    return path if path.suffix else path.with_suffix(suffix)


def _env_name(env: Any) -> str:
    """The env's ID if it has one (``'Pendulum-v1'``), else its class name, for error messages."""
    spec = None
    if isinstance(env, VecEnv):
        spec = env.get_attr("spec", indices=0)[0] if env.has_attr("spec") else None
    elif isinstance(env, gym.Env):
        spec = env.spec
    return repr(spec.id) if spec is not None else type(getattr(env, "unwrapped", env)).__name__


def _space_mismatch(source: str, observation_space: spaces.Space, action_space: spaces.Space, env: Any) -> ValueError:
    """The error for an env whose spaces differ from the model's."""
    return ValueError(
        f"The env {_env_name(env)} does not fit {source}: the model has observation space {observation_space} and "
        f"action space {action_space}, the env has {env.observation_space} and {env.action_space}. Use an env with "
        "the model's spaces (the ID it was trained on, with the same wrappers), or load without `env=` to only predict."
    )


def _write_atomically(path: pathlib.Path, write: Any) -> None:
    """Call ``write(file_object)`` on a temporary file beside ``path``, then rename it onto ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as file:
            write(file)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


class TDMPCPC2(OffPolicyAlgorithm):
    """TD-M(PC)^2: TD-MPC2 with a policy constraint (the planner's Gaussian as a prior for pi).

    The environment is driven by MPPI planning in a learned latent world model; the world model is
    trained with TD-MPC2's joint-embedding loss and pi with a Q-maximising objective plus a
    log-likelihood term under the behaviour Gaussian stored in the replay buffer, weighted
    ``prior_coef * action_dim / 61`` and active only while the Q scale ``S_q`` exceeds
    ``scale_threshold``. Defaults are the paper's (Table 1 / the reference config).

    Usage: ``TDMPCPC2("h1hand-run")`` (an env ID or object alone) or ``TDMPCPC2("TDMPCPolicy", env)``.

    :param policy: ``"TDMPCPolicy"`` (alias ``"MlpPolicy"``) or the policy class; may also be the env
    :param env: the environment (an env ID, a ``gym.Env`` or a ``VecEnv``)
    :param learning_rate: Adam learning rate (or schedule) of world model and policy
    :param buffer_size: replay buffer capacity in transitions
    :param learning_starts: random seed steps before planning and learning; ``None``:
        ``max(1000, 5 * episode_length)``
    :param batch_size: sub-trajectories per update
    :param tau: Polyak rate of the target Q ensemble
    :param discount: discount factor; ``None``: from the env's time limit ``L``:
        ``clip((L/5 - 1) / (L/5), 0.95, 0.995)``
    :param train_freq: update every ``train_freq`` env steps
    :param gradient_steps: updates per rollout; ``-1`` (default) one per collected transition (UTD 1)
    :param pretrain_steps: updates of the burst at the first update; ``None``: ``learning_starts``
    :param horizon: planning horizon ``H`` (sub-trajectories have ``H + 1`` steps)
    :param iterations: MPPI iterations; ``None``: 6, or 8 when ``action_dim >= 20``
    :param num_samples: MPPI samples per iteration
    :param num_elites: elites per iteration
    :param num_pi_trajs: samples proposed by the policy pi
    :param temperature: MPPI temperature
    :param min_std: lower bound of the planner std (also of the stored std in the prior)
    :param max_std: initial/upper planner std
    :param policy_objective: the policy update: ``"tdmpcpc2"`` (default, the constrained objective),
        ``"tdmpc2"`` (the Q term alone), ``"tdmpc_bc"`` (Q term + ``prior_coef * ||pi(z) - a||^2`` to
        the stored actions), ``"tdmpc_bc_mean"`` (the same to the stored planner means), ``"bc"``
        (beta = infinity: the planner's log-likelihood alone) or ``"awac"`` (AWAC-MPC); the reference
        config's ``actor_mode`` names (``residual``, ``sac``, ``bc_sac``, ``bc``, ``awac``) are accepted
        too. See :mod:`sb3_tdmpc_pc2.losses`.
    :param prior_coef: beta, the weight of the policy constraint (0 gives TD-MPC2); for ``tdmpc_bc`` and
        ``tdmpc_bc_mean`` the weight of the squared error
    :param scale_threshold: s, the prior is active only while ``S_q > s``
    :param entropy_coef: alpha, entropy weight of the policy loss
    :param awac_lambda: temperature lambda of the AWAC weights ``exp(advantage / lambda)``
    :param nominal_policy_prob: probability that an episode (after the seed phase) is collected by the
        nominal policy pi instead of the planner, pi's Gaussian being stored as its behaviour
        distribution (the paper's Fig. 1 uses 0.5); logged as ``rollout/pi_collected_share``
    :param rho: temporal weight ``rho^t`` of all losses
    :param consistency_coef: weight of the latent consistency loss
    :param reward_coef: weight of the reward loss
    :param value_coef: weight of the value loss
    :param enc_lr_scale: encoder learning rate relative to ``learning_rate``
    :param grad_clip_norm: gradient-norm clip of both optimisers
    :param num_bins: two-hot bins of reward and value
    :param vmin: lowest bin (symlog space)
    :param vmax: highest bin (symlog space)
    :param model_size: world-model preset (1, 5, 19, 48, 317); sizes in ``policy_kwargs`` override it
    :param preset: a named configuration from :data:`sb3_tdmpc_pc2.presets.PRESETS` (``"cpu-demo"``); the
        keywords given explicitly override its values
    :param episodic: ``True``: true terminations do not bootstrap; ``False``: bootstrap through them
        (the reference code, for faithful reproductions)
    :param replay_buffer_class: ``PlannerReplayBuffer`` or a subclass
    :param replay_buffer_kwargs: extra keyword arguments of the replay buffer
    :param policy_kwargs: architecture sizes (``latent_dim``, ``mlp_dim``, ``enc_dim``,
        ``num_enc_layers``, ``num_q``, ``simnorm_dim``), ``use_planner``, ``log_prob_convention``,
        ``compile`` (``torch.compile`` the planner and losses, eager fallback)...
    :param stats_window_size: window of the rollout statistics
    :param tensorboard_log: tensorboard log folder
    :param verbose: 0 silent, 1 info, 2 debug
    :param seed: random seed
    :param device: torch device
    :param _init_setup_model: build the networks at construction
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"TDMPCPolicy": TDMPCPolicy, "MlpPolicy": TDMPCPolicy}
    policy: TDMPCPolicy
    policy_class: type[TDMPCPolicy]
    replay_buffer: PlannerReplayBuffer
    replay_buffer_class: type[PlannerReplayBuffer] | None
    observation_space: spaces.Box  # Box spaces only: the replay buffer and the policy refuse others
    action_space: spaces.Box

    @checks_keywords(policy_kwargs=TDMPCPolicy)
    @accepts_preset
    def __init__(
        self,
        policy: str | type[TDMPCPolicy] | GymEnv = "TDMPCPolicy",
        env: GymEnv | str | None = None,
        learning_rate: float | Schedule = 3e-4,
        buffer_size: int = 1_000_000,
        learning_starts: int | None = None,
        batch_size: int = 256,
        tau: float = 0.01,
        discount: float | None = None,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = -1,
        pretrain_steps: int | None = None,
        horizon: int = 3,
        iterations: int | None = None,
        num_samples: int = 512,
        num_elites: int = 64,
        num_pi_trajs: int = 24,
        temperature: float = 0.5,
        min_std: float = 0.05,
        max_std: float = 2.0,
        policy_objective: str = "tdmpcpc2",
        prior_coef: float = 1.0,
        scale_threshold: float = 2.0,
        entropy_coef: float = 1e-4,
        awac_lambda: float = 1.0 / 3.0,
        nominal_policy_prob: float = 0.0,
        rho: float = 0.5,
        consistency_coef: float = 20.0,
        reward_coef: float = 0.1,
        value_coef: float = 0.1,
        enc_lr_scale: float = 0.3,
        grad_clip_norm: float = 20.0,
        num_bins: int = 101,
        vmin: float = -10.0,
        vmax: float = 10.0,
        model_size: int = 5,
        preset: str | None = None,  # resolved by @accepts_preset before this body runs
        episodic: bool = True,
        replay_buffer_class: type[PlannerReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        if env is None and not (isinstance(policy, type) or policy in self.policy_aliases):
            policy, env = "TDMPCPolicy", policy  # TDMPCPC2("h1hand-run") / TDMPCPC2(env)
        super().__init__(
            policy,  # type: ignore[arg-type]  # after the swap above: a policy name or class
            env,  # type: ignore[arg-type]  # after the swap above: an env, an env ID or None
            learning_rate,
            buffer_size=buffer_size,
            learning_starts=0 if learning_starts is None else learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=0.99 if discount is None else discount,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            replay_buffer_class=replay_buffer_class or PlannerReplayBuffer,
            replay_buffer_kwargs=replay_buffer_kwargs,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            support_multi_env=True,
            sde_support=False,
            supported_action_spaces=None,
        )
        self.discount, self.pretrain_steps = discount, pretrain_steps
        self.horizon, self.iterations, self.num_samples, self.num_elites = horizon, iterations, num_samples, num_elites
        self.num_pi_trajs, self.temperature, self.min_std, self.max_std = num_pi_trajs, temperature, min_std, max_std
        self.policy_objective = resolve_policy_objective(policy_objective)
        self.prior_coef, self.scale_threshold, self.entropy_coef = prior_coef, scale_threshold, entropy_coef
        self.awac_lambda, self.nominal_policy_prob = awac_lambda, nominal_policy_prob
        self.rho, self.consistency_coef, self.reward_coef, self.value_coef = (
            rho,
            consistency_coef,
            reward_coef,
            value_coef,
        )
        self.enc_lr_scale, self.grad_clip_norm = enc_lr_scale, grad_clip_norm
        self.num_bins, self.vmin, self.vmax, self.model_size = num_bins, vmin, vmax, model_size
        self.episodic = episodic
        self._validate_hyperparameters()
        if self.env is not None:
            transposed = unwrap_vec_wrapper(self.env, VecTransposeImage)  # report the env's own image shape
            own_space = transposed.venv.observation_space if transposed is not None else self.observation_space
            self._check_spaces(own_space, self.action_space)
            if _init_setup_model:
                episode_length = None
                if discount is None or learning_starts is None:
                    episode_length = self._episode_length(self.env, need=discount is None)
                if discount is None:
                    self.gamma = episode_discount(episode_length)  # type: ignore[arg-type]  # need=True: an int
                if learning_starts is None:
                    self.learning_starts = max(1000, 5 * episode_length) if episode_length else 1000
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ checks
    def _validate_hyperparameters(self) -> None:
        checks = [
            (self.horizon >= 1, f"horizon must be >= 1, got {self.horizon}"),
            (self.num_samples >= 1, f"num_samples must be >= 1, got {self.num_samples}"),
            (
                1 <= self.num_elites <= self.num_samples,
                f"num_elites ({self.num_elites}) must be in [1, num_samples ({self.num_samples})]",
            ),
            (
                0 <= self.num_pi_trajs < self.num_samples,
                f"num_pi_trajs ({self.num_pi_trajs}) must be in [0, num_samples ({self.num_samples}))",
            ),
            (self.iterations is None or self.iterations >= 1, f"iterations must be >= 1, got {self.iterations}"),
            (0 < self.min_std <= self.max_std, f"need 0 < min_std <= max_std, got {self.min_std}, {self.max_std}"),
            (self.temperature > 0, f"temperature must be > 0, got {self.temperature}"),
            (self.prior_coef >= 0, f"prior_coef must be >= 0, got {self.prior_coef}"),
            (self.entropy_coef >= 0, f"entropy_coef must be >= 0, got {self.entropy_coef}"),
            (self.awac_lambda > 0, f"awac_lambda must be > 0, got {self.awac_lambda}"),
            (
                0 <= self.nominal_policy_prob <= 1,
                f"nominal_policy_prob must be in [0, 1], got {self.nominal_policy_prob}",
            ),
            (0 < self.rho <= 1, f"rho must be in (0, 1], got {self.rho}"),
            (0 < self.tau <= 1, f"tau must be in (0, 1], got {self.tau}"),
            (self.batch_size >= 1, f"batch_size must be >= 1, got {self.batch_size}"),
            (self.grad_clip_norm > 0, f"grad_clip_norm must be > 0, got {self.grad_clip_norm}"),
            (self.num_bins >= 2, f"num_bins must be >= 2, got {self.num_bins}"),
            (self.vmin < self.vmax, f"need vmin < vmax, got {self.vmin}, {self.vmax}"),
            (self.buffer_size > self.horizon, f"buffer_size must exceed horizon, got {self.buffer_size}"),
            (self.discount is None or 0 <= self.discount <= 1, f"discount must be in [0, 1], got {self.discount}"),
            (self.pretrain_steps is None or self.pretrain_steps >= 0, "pretrain_steps must be >= 0"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"Invalid hyperparameter: {message}.")

    @staticmethod
    def _check_spaces(observation_space: spaces.Space, action_space: spaces.Space) -> None:
        if not isinstance(action_space, spaces.Box):
            raise TypeError(
                f"TDMPCPC2 needs a continuous (Box) action space, got {action_space}. For discrete actions use "
                "an algorithm such as DQN or PPO."
            )
        if not np.all(np.isfinite(action_space.low)) or not np.all(np.isfinite(action_space.high)):
            raise ValueError(f"TDMPCPC2 needs a bounded action space, got {action_space}; rescale it to [-1, 1].")
        if isinstance(observation_space, spaces.Dict):
            raise TypeError(
                "TDMPCPC2 takes flat vector observations, got a Dict observation space. Wrap the env in "
                "gymnasium.wrappers.FlattenObservation."
            )
        if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
            raise TypeError(
                f"TDMPCPC2 takes flat vector observations, got {observation_space} (images are not supported). "
                "Use state observations, or wrap the env in gymnasium.wrappers.FlattenObservation."
            )

    def _check_batch_fits(self) -> None:
        """Refuse a ``batch_size`` that the replay buffer can never hold, for the current ``n_envs``.

        A batch of windows needs ``horizon + ceil(batch_size / n_envs)`` steps in each env's stream (see
        :meth:`_replay_buffer_ready`); each stream keeps ``buffer_size // n_envs`` steps. When that is fewer,
        updates would wait forever and nothing would be learned.

        :raises ValueError: naming both numbers and the ``buffer_size`` (or ``batch_size``) that would fit
        """
        if getattr(self, "replay_buffer", None) is None:
            return  # not set up yet (``_init_setup_model=False``): checked by ``_setup_model``
        n_envs, horizon = self.n_envs, self.horizon
        needed = horizon + -(-self.batch_size // n_envs)
        capacity = self.replay_buffer.buffer_size  # steps per env
        if capacity >= needed:
            return
        per_env = f" per env (n_envs={n_envs})" if n_envs > 1 else ""
        fixes = [f"buffer_size >= {n_envs * needed}"]
        if capacity > horizon:
            fixes.append(f"batch_size <= {n_envs * (capacity - horizon)}")
        if n_envs > 1:
            fixes.append("fewer envs")
        raise ValueError(
            f"The replay buffer can never hold a batch: batch_size={self.batch_size} needs {needed} steps{per_env} "
            f"(horizon {horizon} + batch_size / n_envs), but buffer_size={self.buffer_size} keeps {capacity}{per_env}, "
            f"so no update would ever run. Use {' or '.join(fixes)}."
        )

    @staticmethod
    def _episode_length(env: VecEnv, need: bool) -> int | None:
        """The time limit of the env: its spec, a TimeLimit wrapper, or the env's own ``episode_length``."""
        for attr in ("spec", "_max_episode_steps", "episode_length"):
            # has_attr first: a missing attribute kills a SubprocVecEnv worker instead of raising here.
            if not env.has_attr(attr):
                continue
            value = env.get_attr(attr, indices=0)[0]
            value = getattr(value, "max_episode_steps", value)
            if isinstance(value, (int, np.integer)) and value > 0:
                return int(value)
        if need:
            raise ValueError(
                "Could not infer the episode length (no time limit in the env's spec) to set the discount. "
                "Pass `discount=` explicitly (e.g. 0.99), or register the env with `max_episode_steps`."
            )
        return None

    # ------------------------------------------------------------------ setup
    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        action_dim = int(np.prod(self.action_space.shape))
        iterations = self.iterations if self.iterations is not None else 6 + 2 * (action_dim >= 20)
        self.planner_config = PlannerConfig(
            horizon=self.horizon,
            iterations=iterations,
            num_samples=self.num_samples,
            num_elites=self.num_elites,
            num_pi_trajs=self.num_pi_trajs,
            temperature=self.temperature,
            min_std=self.min_std,
            max_std=self.max_std,
            discount=self.gamma,
        )
        assert self.replay_buffer_class is not None
        self.replay_buffer = self.replay_buffer_class(
            self.buffer_size,
            self.observation_space,
            self.action_space,
            device=self.device,
            n_envs=self.n_envs,
            horizon=self.horizon,
            episodic=self.episodic,
            **self.replay_buffer_kwargs,
        )
        if self.env is not None:  # without an env (a model loaded to predict, e.g. with buffer_size=1): at set_env
            self._check_batch_fits()
        policy_kwargs = {"model_size": self.model_size, **self.policy_kwargs}
        self.policy = self.policy_class(
            self.observation_space,
            self.action_space,
            self.lr_schedule,
            num_bins=self.num_bins,
            vmin=self.vmin,
            vmax=self.vmax,
            enc_lr_scale=self.enc_lr_scale,
            planner=self.planner_config,
            **policy_kwargs,
        ).to(self.device)
        self._use_compiled(self.policy.compile is True)
        self._convert_train_freq()
        self._pretrained = False
        self._reset_rollout_state()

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

    def _reset_rollout_state(self) -> None:
        self._warm_start: th.Tensor | None = None
        self._episode_starts_rollout = np.ones(self.n_envs, dtype=bool)
        self._last_plan_mean: np.ndarray | None = None
        self._last_plan_std: np.ndarray | None = None
        self._plan_std_log: list[float] = []
        self._pi_episodes = np.zeros(self.n_envs, dtype=bool)  # envs whose current episode pi collects
        self._pi_collected_log: list[float] = []
        self._train_sums: dict[str, th.Tensor] = {}  # train/* sums since the last dump
        self._train_count = 0

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        keep_freed_memory()  # the update's large temporaries reuse freed memory instead of fresh pages
        if reset_num_timesteps or not hasattr(self, "_episode_starts_rollout"):
            self._reset_rollout_state()  # the env was reset: start fresh episodes
        if self.policy.compile == "auto" and not self._compiled and self._compile_pays():
            self._use_compiled(True)
            self.logger.info(
                "Compiling the planner and the losses (torch.compile): the first plan and the first updates take a "
                "few minutes (seconds once Inductor's cache is warm). "
                "policy_kwargs=dict(compile=False) keeps them eager."
            )
        if self._total_timesteps <= self.learning_starts:
            warnings.warn(
                f"learn() stops at step {self._total_timesteps}, within the seed phase (learning_starts = "
                f"{self.learning_starts} random steps): nothing will be learned. Train for more than "
                f"{self.learning_starts} steps, or pass a smaller `learning_starts=`.",
                stacklevel=4,
            )
        return result

    # ------------------------------------------------------------------ collection
    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        if self.num_timesteps < learning_starts:
            scaled = self.policy.scale_action(np.array([self.action_space.sample() for _ in range(n_envs)]))
            mean, std = scaled, np.full_like(scaled, RANDOM_ACTION_STD)
        else:
            scaled, mean, std = self._act(th.as_tensor(np.asarray(self._last_obs), device=self.device))
        if action_noise is not None:
            scaled = np.clip(scaled + action_noise(), -1, 1)
        self._last_plan_mean, self._last_plan_std = mean.astype(np.float32), std.astype(np.float32)
        scaled = scaled.astype(np.float32)
        return self.policy.unscale_action(scaled), scaled

    def _act(self, obs: th.Tensor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The training rollout's (action, behaviour mean, behaviour std): planned, or pi's for the envs
        whose episode was drawn for the nominal policy (``nominal_policy_prob``)."""
        starts = self._episode_starts_rollout
        if self.nominal_policy_prob == 0:  # every env plans: one call, no per-env bookkeeping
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

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        if self._vec_normalize_env is not None:
            new_obs_ = self._vec_normalize_env.get_original_obs()
            reward_ = self._vec_normalize_env.get_original_reward()
        else:
            self._last_original_obs, new_obs_, reward_ = self._last_obs, new_obs, reward
        # A Box observation space: observations are arrays, never SB3's dicts of arrays.
        next_obs = cast(np.ndarray, deepcopy(new_obs_))
        for i, done in enumerate(dones):
            terminal_obs = infos[i].get("terminal_observation")
            if done and terminal_obs is not None:
                if self._vec_normalize_env is not None:
                    terminal_obs = self._vec_normalize_env.unnormalize_obs(terminal_obs)
                next_obs[i] = terminal_obs
        cast(PlannerReplayBuffer, replay_buffer).add(  # self.replay_buffer
            cast(np.ndarray, self._last_original_obs),
            next_obs,
            buffer_action,
            reward_,
            dones,
            infos,
            plan_mean=self._last_plan_mean,
            plan_std=self._last_plan_std,
        )
        self._last_obs = new_obs
        if self._vec_normalize_env is not None:
            self._last_original_obs = new_obs_
        self._episode_starts_rollout = np.asarray(dones, dtype=bool).copy()

    # ------------------------------------------------------------------ training
    def _update_learning_rate(self, optimizers: list[th.optim.Optimizer] | th.optim.Optimizer) -> None:
        lr = self.lr_schedule(self._current_progress_remaining)
        self.logger.record("train/learning_rate", lr)
        for optimizer in optimizers if isinstance(optimizers, list) else [optimizers]:
            for group in optimizer.param_groups:
                group["lr"] = lr * group.get("lr_scale", 1.0)

    def _replay_buffer_ready(self, batch_size: int) -> bool:
        """Whether the buffer holds enough steps to sample a batch of windows.

        Each env's stream needs ``horizon + batch_size / n_envs`` steps (the windows of ``horizon + 1``
        steps that one batch draws). This is not the case after loading a model without its replay
        buffer (rl-zoo3's ``--trained-agent``), or with ``learning_starts`` below it: updates then wait,
        and resume at the usual rate without a burst. Logged once per wait.
        """
        needed = self.horizon + -(-batch_size // self.n_envs)
        stored = self.replay_buffer.size()
        if stored >= needed:
            self._announced_wait = False
            return True
        if not getattr(self, "_announced_wait", False):
            self._announced_wait = True
            self.logger.info(
                f"The replay buffer holds {stored} steps per env: updates wait until it holds {needed} "
                f"(horizon + batch_size / n_envs), then continue at one update per step."
            )
        return False

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        if not self._replay_buffer_ready(batch_size):
            return
        burst = not self._pretrained
        if burst:
            # The seed-phase burst: as many updates as seed steps, at once.
            gradient_steps = self.pretrain_steps if self.pretrain_steps is not None else max(self.learning_starts, 1)
            self._pretrained = True
        if gradient_steps <= 0:
            return
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.policy.model_optimizer, self.policy.pi_optimizer])
        progress = None
        if burst:
            progress = BurstProgress(
                gradient_steps,
                self.logger,
                self.num_timesteps,
                self._n_updates,
                self.verbose,
                progress_bar=getattr(self, "_show_progress_bar", False),
            )
        sums = self._train_sums
        for done in range(1, gradient_steps + 1):
            for key, value in self._update(batch_size).items():
                value = value.detach().float()
                sums[key] = sums[key].add_(value) if key in sums else value.clone()
            self._train_count += 1
            if progress is not None:
                progress.update(done, sums, self._train_count)
        if progress is not None:
            progress.close()
        self.policy.set_training_mode(False)
        if self._compiled and not getattr(self, "_cache_marked", False):
            mark_cache_warm(self._compile_signature())  # the decision and the update have compiled by now
            self._cache_marked = True
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")

    def _record_train_stats(self) -> None:
        """Record the ``train/*`` means over the updates since the last dump. Kept as device tensors until
        then, so an update never waits for the device to report a number."""
        for key, total in self._train_sums.items():
            self.logger.record(f"train/{key}", (total / self._train_count).item())
        self._train_sums, self._train_count = {}, 0

    def _update(self, batch_size: int) -> dict[str, th.Tensor]:
        """One world-model step, one constrained policy step and the target update."""
        data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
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

    def dump_logs(self) -> None:
        if self._plan_std_log:
            self.logger.record("rollout/plan_std", safe_mean(self._plan_std_log))
            self._plan_std_log = []
        if self._pi_collected_log:
            self.logger.record("rollout/pi_collected_share", safe_mean(self._pi_collected_log))
            self._pi_collected_log = []
        if self._train_count:
            self._record_train_stats()
        super().dump_logs()

    def learn(
        self: SelfTDMPCPC2,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "TDMPCPC2",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfTDMPCPC2:
        self._show_progress_bar = progress_bar  # the pretraining burst shows its own bar
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    # ------------------------------------------------------------------ saving
    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "planner_config",
            "_warm_start",
            "_episode_starts_rollout",
            "_last_plan_mean",
            "_last_plan_std",
            "_plan_std_log",
            "_pi_episodes",
            "_pi_collected_log",
            "_announced_wait",
            "_show_progress_bar",
            "_train_sums",
            "_train_count",
            "_compiled",
            "_world_model_loss",
            "_policy_loss",
            "_objective",
            "_fused_step",
            "_adam_groups",
            "_cache_marked",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.model_optimizer", "policy.pi_optimizer"], []

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """Save as SB3 does, atomically: a temporary file beside the target is renamed onto it."""
        if isinstance(path, io.BufferedIOBase):
            return super().save(path, exclude, include)
        _write_atomically(_atomic_target(path, ".zip"), lambda file: BaseAlgorithm.save(self, file, exclude, include))

    def save_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """Save the replay buffer (pickle) atomically."""
        if isinstance(path, io.BufferedIOBase):
            return super().save_replay_buffer(path)
        _write_atomically(_atomic_target(path, ".pkl"), super().save_replay_buffer)

    @classmethod
    def load(  # type: ignore[override]  # device, custom_objects, ... are keywords only, checked by name
        cls: type[SelfTDMPCPC2],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | str | None = None,
        **kwargs: Any,
    ) -> SelfTDMPCPC2:
        """Load a model as SB3 does; ``env`` may also be an env ID (``"Pendulum-v1"``), as for the constructor.
        Keywords other than the constructor's and SB3's ``load`` ones are refused."""
        inits = [klass.__init__ for klass in cls.__mro__ if issubclass(klass, TDMPCPC2) and "__init__" in vars(klass)]
        valid = {
            *(name for init in inits for name in keyword_names(init)),
            "custom_objects",
            "print_system_info",
            "force_reset",
        }
        if unknown := [key for key in kwargs if key not in valid]:
            raise UnknownKeywordError(f"{cls.__name__}.load", unknown, valid)
        env = maybe_make_env(env, kwargs.get("verbose", 0)) if isinstance(env, str) else env
        try:
            model = super().load(path, env=env, **kwargs)
        except ValueError as error:
            if env is None or "spaces do not match" not in str(error):
                raise
            data, _, _ = load_from_zip_file(path, device="cpu", custom_objects=kwargs.get("custom_objects"))
            assert data is not None
            saved = data["observation_space"], data["action_space"]
            raise _space_mismatch(f"the model saved at {path}", *saved, env) from error
        model._pretrained = model._n_updates > 0
        return model

    def set_env(self, env: GymEnv | str, force_reset: bool = True) -> None:
        """Set the env to learn on, as SB3 does (or an env ID, as for the constructor); an env with other spaces
        is refused with both spaces named."""
        env = maybe_make_env(env, self.verbose) if isinstance(env, str) else env
        try:
            super().set_env(env, force_reset)
        except ValueError as error:
            if "spaces do not match" not in str(error):
                raise
            raise _space_mismatch("this model", self.observation_space, self.action_space, env) from error
        self._check_batch_fits()


class TDMPC2(TDMPCPC2):
    """TD-MPC2: :class:`TDMPCPC2` with the policy constraint off (``policy_objective="tdmpc2"``: the Q term
    alone), for side-by-side runs."""

    def __init__(
        self, policy: str | type[TDMPCPolicy] | GymEnv = "TDMPCPolicy", env: GymEnv | str | None = None, **kwargs: Any
    ) -> None:
        objective = kwargs.setdefault("policy_objective", "tdmpc2")
        if resolve_policy_objective(objective) != "tdmpc2":
            raise ValueError(
                f"TDMPC2 is the policy_objective='tdmpc2' baseline; for policy_objective={objective!r} use "
                "TDMPCPC2(policy_objective=...)."
            )
        kwargs.setdefault("prior_coef", 0.0)
        super().__init__(policy, env, **kwargs)
