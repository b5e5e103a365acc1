"""``TDMPCPC2`` (TD-M(PC)^2) and ``TDMPC2`` as Stable-Baselines3 off-policy algorithms."""

from __future__ import annotations

import contextlib
import warnings
from copy import deepcopy
from typing import Any, ClassVar, TypeVar, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import safe_mean
from stable_baselines3.common.vec_env import VecTransposeImage, unwrap_vec_wrapper

from sb3_tdmpc_pc2.acting import RolloutActingMixin
from sb3_tdmpc_pc2.allocator import keep_freed_memory
from sb3_tdmpc_pc2.buffer import RANDOM_ACTION_STD, PlannerReplayBuffer
from sb3_tdmpc_pc2.checks import (
    check_batch_fits,
    check_hyperparameters,
    check_spaces,
    find_episode_length,
)
from sb3_tdmpc_pc2.compile import announce_compiles, mark_cache_warm
from sb3_tdmpc_pc2.keywords import checks_keywords
from sb3_tdmpc_pc2.losses import resolve_policy_objective
from sb3_tdmpc_pc2.math import episode_discount
from sb3_tdmpc_pc2.planner import PlannerConfig
from sb3_tdmpc_pc2.policy import TDMPCPolicy, import_inductor_dependencies_quietly
from sb3_tdmpc_pc2.presets import accepts_preset, torch_threads
from sb3_tdmpc_pc2.progress import BurstProgress
from sb3_tdmpc_pc2.random_streams import TorchStream, training_stream_seed
from sb3_tdmpc_pc2.saving import SavingMixin
from sb3_tdmpc_pc2.update import UpdateMixin

SelfTDMPCPC2 = TypeVar("SelfTDMPCPC2", bound="TDMPCPC2")
#: The policy's keywords that ``_setup_model`` sets from the algorithm's own: not keys of ``policy_kwargs``.
POLICY_KEYWORDS_SET = ("num_bins", "vmin", "vmax", "enc_lr_scale", "planner")


class TDMPCPC2(SavingMixin, UpdateMixin, RolloutActingMixin, OffPolicyAlgorithm):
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
        ``tdmpc_bc_mean`` the weight of the squared error; ``None`` (default): 1.0, or 0.0 with
        ``policy_objective="tdmpc2"``, whose loss has no prior term (so ``TDMPC2`` shares this default too)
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
    :param num_threads: torch threads within ``learn`` and ``predict`` (restored after each): ``"auto"`` (default)
        one for a small model (no larger than the 1M size: a preset, ``cpu_small``), unless the user set the count
        (``torch.set_num_threads``, ``OMP_NUM_THREADS``, a command line's flag), else torch's count as it is; an int:
        that many; ``None``: torch's count as it is. See :func:`sb3_tdmpc_pc2.presets.torch_threads`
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

    @checks_keywords(policy_kwargs=TDMPCPolicy, reserved={"policy_kwargs": POLICY_KEYWORDS_SET})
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
        prior_coef: float | None = None,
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
        num_threads: int | str | None = "auto",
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
        try:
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
        except AssertionError as error:  # SB3's bare assert on an unbounded Box: our message, with the fix
            if "finite lower and upper bound" not in str(error) or not hasattr(self, "action_space"):
                raise
            try:
                check_spaces(self.observation_space, self.action_space)
            except ValueError as refused:
                raise refused from None
            raise
        self.discount, self.pretrain_steps = discount, pretrain_steps
        self.horizon, self.iterations, self.num_samples, self.num_elites = horizon, iterations, num_samples, num_elites
        self.num_pi_trajs, self.temperature, self.min_std, self.max_std = num_pi_trajs, temperature, min_std, max_std
        self.policy_objective = resolve_policy_objective(policy_objective)
        if prior_coef is None:
            prior_coef = 0.0 if self.policy_objective == "tdmpc2" else 1.0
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
        self.episodic, self.num_threads = episodic, num_threads
        check_hyperparameters(self)
        if self.env is not None:
            transposed = unwrap_vec_wrapper(self.env, VecTransposeImage)  # report the env's own image shape
            own_space = transposed.venv.observation_space if transposed is not None else self.observation_space
            check_spaces(own_space, self.action_space)
            if _init_setup_model:
                episode_length = None
                if discount is None or learning_starts is None:
                    episode_length = find_episode_length(self.env, need=discount is None)
                if discount is None:
                    self.gamma = episode_discount(episode_length)  # type: ignore[arg-type]  # need=True: an int
                if learning_starts is None:
                    self.learning_starts = max(1000, 5 * episode_length) if episode_length else 1000
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ setup
    def _check_batch_fits(self) -> None:
        """Refuse a ``batch_size`` the replay buffer can never hold (:func:`~sb3_tdmpc_pc2.checks.check_batch_fits`)."""
        if getattr(self, "replay_buffer", None) is None:
            return  # not set up yet (``_init_setup_model=False``): checked by ``_setup_model``
        check_batch_fits(self.batch_size, self.n_envs, self.horizon, self.replay_buffer.buffer_size, self.buffer_size)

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

    def set_random_seed(self, seed: int | None = None) -> None:
        """Seed the global generators as SB3 does, and the training stream that the rollout plans and updates draw
        from (:mod:`sb3_tdmpc_pc2.random_streams`; a packed seed's draw from the pack's): everything else a model
        draws comes from the global streams, in the same order packed or alone."""
        super().set_random_seed(seed)
        self._training_stream = TorchStream(training_stream_seed(seed), self.device)

    def _training_draws(self) -> contextlib.AbstractContextManager[Any]:
        """The training stream, for a rollout plan's or the updates' block (a packed seed: the pack's, set by it)."""
        if self._pack_member is not None:
            return contextlib.nullcontext()
        return self._training_stream

    def _use_compiled(self, enabled: bool) -> None:
        if enabled:  # before torch.compile imports them with torch's DeprecationWarnings
            import_inductor_dependencies_quietly()
        super()._use_compiled(enabled)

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
        if not hasattr(self, "_pack_member"):
            self._pack_member = None  # a seed of a pack (sb3_tdmpc_pc2.lockstep) plans and updates with the others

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
            with self._training_draws():
                scaled, mean, std = self._act(th.as_tensor(np.asarray(self._last_obs), device=self.device))
        if action_noise is not None:
            scaled = np.clip(scaled + action_noise(), -1, 1)
        self._last_plan_mean, self._last_plan_std = mean.astype(np.float32), std.astype(np.float32)
        scaled = scaled.astype(np.float32)
        return self.policy.unscale_action(scaled), scaled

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
        buffer = self.replay_buffer
        stored = buffer.sampleable_size() if hasattr(buffer, "sampleable_size") else buffer.size()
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
        with self._training_draws():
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
        if total_timesteps < 0:
            raise ValueError(
                f"learn(total_timesteps={total_timesteps}): the number of env steps to train for must be >= 0 "
                "(with reset_num_timesteps=False it counts on from model.num_timesteps). Pass a positive number."
            )
        self._show_progress_bar = progress_bar  # the pretraining burst shows its own bar
        with torch_threads(self.policy.size, self.num_threads), announce_compiles(self.verbose >= 1):
            return super().learn(
                total_timesteps=total_timesteps,
                callback=callback,
                log_interval=log_interval,
                tb_log_name=tb_log_name,
                reset_num_timesteps=reset_num_timesteps,
                progress_bar=progress_bar,
            )

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Plan with MPPI (``TDMPCPolicy.predict``: the state is the planner's warm start) on the threads of
        ``num_threads``.

        :raises ValueError: for an observation with NaN or inf (a planner fed one would return an action that
            means nothing, as SB3's SAC refuses it too)
        """
        if isinstance(observation, np.ndarray) and observation.dtype.kind == "f" and not np.isfinite(observation).all():
            where = np.argwhere(~np.isfinite(observation))[:5].tolist()
            raise ValueError(
                f"predict() got an observation with NaN or inf (at index {', '.join(map(str, where))}): the action "
                "would mean nothing. Check the env's observations (or VecNormalize's statistics) before predict(); "
                "stable_baselines3.common.vec_env.VecCheckNan(env, raise_exception=True) finds the step that made it."
            )
        with torch_threads(self.policy.size, self.num_threads), announce_compiles(self.verbose >= 1):
            return super().predict(observation, state, episode_start, deterministic)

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
            "_pack_member",
            "_training_stream",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.model_optimizer", "policy.pi_optimizer"], []


class TDMPC2(TDMPCPC2):
    """TD-MPC2: :class:`TDMPCPC2` with the policy constraint off (``policy_objective="tdmpc2"``: the Q term
    alone), for side-by-side runs. Every other keyword and default is :class:`TDMPCPC2`'s, ``prior_coef``'s
    included (0.0 for this objective, which has no prior term)."""

    def __init__(
        self, policy: str | type[TDMPCPolicy] | GymEnv = "TDMPCPolicy", env: GymEnv | str | None = None, **kwargs: Any
    ) -> None:
        objective = kwargs.setdefault("policy_objective", "tdmpc2")
        if resolve_policy_objective(objective) != "tdmpc2":
            raise ValueError(
                f"TDMPC2 is the policy_objective='tdmpc2' baseline; for policy_objective={objective!r} use "
                "TDMPCPC2(policy_objective=...)."
            )
        super().__init__(policy, env, **kwargs)
