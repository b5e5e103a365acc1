"""``TDMPCPolicy``: the world model, its optimisers and the MPPI planner behind SB3's ``predict``."""

from __future__ import annotations

import contextlib
import importlib
import sys
import warnings
from collections.abc import Callable, Iterator
from typing import Any, ClassVar, NamedTuple, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import Schedule

from sb3_tdmpc_pc2.compile import maybe_compile
from sb3_tdmpc_pc2.math import RunningScale
from sb3_tdmpc_pc2.planner import PlannerConfig, plan
from sb3_tdmpc_pc2.world_model import WorldModel, resolve_model_size


class Act(NamedTuple):
    """One decision for every env: the action, the behaviour Gaussian to store, the next warm start."""

    action: th.Tensor  #: action in [-1, 1], (n_envs, action_dim)
    mean: th.Tensor  #: behaviour mean mu (the planner's mu_plan), (n_envs, action_dim)
    std: th.Tensor  #: behaviour std sigma, (n_envs, action_dim)
    warm_start: th.Tensor  #: the planner's mean over the horizon, (n_envs, horizon, action_dim)


def import_inductor_dependencies_quietly() -> None:
    """Import ``torch.utils.mkldnn`` with torch's own ``torch.jit.script_method`` DeprecationWarning filtered.

    ``torch.compile``'s Inductor imports it at the first compile (``torch._inductor.fx_passes.pre_grad`` imports
    ``torch.fx.experimental.optimization``, which imports it), and its class bodies call the deprecated decorator 14
    times: warnings about torch's code, not the user's, in every compiled run (a zoo run of a ``cpu_small``
    config). The filter holds for this import only; once imported, the module is not run again.
    """
    if "torch.utils.mkldnn" in sys.modules:
        return
    with warnings.catch_warnings():
        warnings.filterwarnings(
            "ignore", message=r"`torch\.jit\.script_method` is (deprecated|not supported)", category=DeprecationWarning
        )
        importlib.import_module("torch.utils.mkldnn")


def _adam_kwargs(device: th.device) -> dict[str, Any]:
    """Fused Adam where this torch build has it for the device, else the multi-tensor one."""
    try:
        p = th.nn.Parameter(th.zeros(1, device=device))
        th.optim.Adam([p], fused=True)
        return {"fused": True}
    except (RuntimeError, TypeError):
        return {"foreach": True}


@th.no_grad()
def planned_action(
    world_model: WorldModel, obs: th.Tensor, warm_start: th.Tensor, keep: th.Tensor | None, config: PlannerConfig
) -> Act:
    """One MPPI decision for observations ``obs``: encoding, the warm start masked by ``keep`` (0 at an
    episode start), the plan, and the action drawn from the planner's Gaussian (clipped). A deterministic
    decision takes the planner's mean ``Act.mean`` instead; drawing the sample anyway keeps one compiled
    graph for both (the draw comes after the plan's, so it changes no other value)."""
    z = world_model.encode(obs)
    if keep is not None:
        warm_start = warm_start * keep
    result = plan(world_model, z, warm_start, config)
    action = (result.action + result.std * th.randn_like(result.action)).clamp(-1.0, 1.0)
    return Act(action, result.action, result.std, result.mean)


def _plan_guard_key(
    world_model: WorldModel, obs: th.Tensor, warm_start: th.Tensor, keep: th.Tensor | None, config: PlannerConfig
) -> tuple[Any, ...]:
    """What the compiled :func:`planned_action` assumes: the model object and mode, shapes, dtypes, settings."""
    return (
        id(world_model),
        world_model.training,
        world_model.q_ensemble.training,
        obs.shape,
        obs.stride(),
        obs.dtype,
        obs.device,
        warm_start.shape,
        warm_start.stride(),
        warm_start.dtype,
        None if keep is None else (keep.shape, keep.stride()),
        config,
    )


class TDMPCPolicy(BasePolicy):
    """Policy of TD-MPC2 / TD-M(PC)^2: a latent world model and an MPPI planner.

    ``predict`` plans with MPPI and returns the planner's action (``deterministic=True``: its mean
    ``mu_plan``; otherwise ``mu_plan + sigma_plan * eps``, clipped). The planner's warm start (its
    previous mean over the horizon, per env) is the recurrent ``state`` that ``predict`` takes and
    returns, an array of shape ``(n_envs, horizon, action_dim)``; ``episode_start=True`` resets an
    env's warm start and a change in batch size resets all of them. With ``use_planner=False`` the
    nominal policy pi acts instead (its mean when deterministic).

    Deterministic planning is repeatable: with ``deterministic=True`` the planner's random draws (MPPI
    samples, pi's proposals, Q heads, the elite choice) come from a generator seeded with
    :attr:`DETERMINISTIC_PLAN_SEED`, reseeded for each row of the batch, so the action is a function of
    (observation, warm start, model): the same row gives the same action, alone or in any batch, and the global
    random state is left as it was. ``deterministic=False`` draws from the global generator as usual.
    Under the paper's evaluation protocol (:attr:`evaluation_protocol` ``"paper"``, which
    :func:`sb3_tdmpc_pc2.evaluation.protocol` sets for a block) a deterministic decision draws fresh noise
    from the global generator instead, as the reference's ``eval_mode`` and TD-MPC2's published curves do:
    still the chosen elite's first action, without the action noise.

    :param observation_space: flat ``Box`` observation space
    :param action_space: ``Box`` action space
    :param lr_schedule: learning-rate schedule
    :param model_size: preset (1, 5, 19, 48 or 317, millions of parameters)
    :param latent_dim, mlp_dim, enc_dim, num_enc_layers, num_q: explicit sizes overriding the preset
    :param simnorm_dim: SimNorm group size
    :param num_bins, vmin, vmax: two-hot discretisation of rewards and values (symlog space)
    :param dropout: dropout of the Q heads' first layer
    :param q_dropout: when the Q heads drop units: ``"train"`` (default) only in the online heads while
        updating, as ``nn.Dropout`` in training mode; ``"always"`` at every call of the online and target
        heads (TD targets, the planner, value estimates), as the reference code and TD-MPC2's published
        runs (docs/algorithms/tdmpcpc2.md says which to choose)
    :param enc_lr_scale: encoder learning rate relative to the rest of the world model
    :param planner: MPPI settings
    :param use_planner: act with the planner (``True``) or with the nominal policy pi
    :param log_prob_convention: ``"reference"`` (default, the paper's) or ``"textbook"``, see
        :func:`sb3_tdmpc_pc2.math.gaussian_log_prob`
    :param scale_tau: Polyak rate of the running Q scale S_q
    :param optimizer_kwargs: extra keyword arguments of the world model's Adam
    :param compile: ``torch.compile`` the MPPI plan and the losses (falls back to eager if compilation
        fails; the first calls then take a minute or two, see :mod:`sb3_tdmpc_pc2.compile`): ``True``,
        ``False``, or ``"auto"`` (default): compiled from a ``learn`` call on CPU that plans at least
        ``AUTO_COMPILE_MIN_STEPS`` steps, eager otherwise
    """

    #: Seed of the planner's random draws in a deterministic call (see the class docstring).
    DETERMINISTIC_PLAN_SEED: ClassVar[int] = 0
    #: What ``deterministic=True`` plans with: ``"fixed"`` noise (the default: repeatable, a function of the
    #: observation) or ``"paper"``'s fresh noise; set it for a block with :func:`sb3_tdmpc_pc2.evaluation.protocol`.
    evaluation_protocol: str = "fixed"

    observation_space: spaces.Box  # both Box, as __init__ checks
    action_space: spaces.Box
    #: The ``compile`` argument. The public setting keeps its name, which shadows ``nn.Module.compile``.
    compile: bool | str  # type: ignore[assignment]  # an attribute in place of nn.Module's method

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        model_size: int = 5,
        latent_dim: int | None = None,
        mlp_dim: int | None = None,
        enc_dim: int | None = None,
        num_enc_layers: int | None = None,
        num_q: int | None = None,
        simnorm_dim: int = 8,
        num_bins: int = 101,
        vmin: float = -10.0,
        vmax: float = 10.0,
        dropout: float = 0.01,
        q_dropout: str = "train",
        enc_lr_scale: float = 0.3,
        planner: PlannerConfig | None = None,
        use_planner: bool = True,
        log_prob_convention: str = "reference",
        scale_tau: float = 0.01,
        optimizer_kwargs: dict[str, Any] | None = None,
        compile: bool | str = "auto",
    ) -> None:
        super().__init__(observation_space, action_space, optimizer_kwargs=optimizer_kwargs, squash_output=True)
        assert isinstance(observation_space, spaces.Box) and isinstance(action_space, spaces.Box)
        self.size = resolve_model_size(
            model_size,
            latent_dim=latent_dim,
            mlp_dim=mlp_dim,
            enc_dim=enc_dim,
            num_enc_layers=num_enc_layers,
            num_q=num_q,
        )
        self.model_size = model_size
        self.simnorm_dim, self.num_bins, self.vmin, self.vmax = simnorm_dim, num_bins, vmin, vmax
        self.dropout, self.q_dropout, self.enc_lr_scale = dropout, q_dropout, enc_lr_scale
        self.planner = planner if planner is not None else PlannerConfig()
        self.use_planner = use_planner
        self.log_prob_convention = log_prob_convention
        self.scale_tau = scale_tau
        if compile not in (True, False, "auto"):
            raise ValueError(f"compile must be True, False or 'auto', got {compile!r}.")
        self.compile = compile
        self._plan_fn: Callable[..., Act] | None = None  # built at the first plan, on the final device
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        self.world_model = WorldModel(
            obs_dim=self.observation_space.shape[0],
            action_dim=self.action_space.shape[0],
            size=self.size,
            simnorm_dim=self.simnorm_dim,
            num_bins=self.num_bins,
            vmin=self.vmin,
            vmax=self.vmax,
            dropout=self.dropout,
            log_prob_convention=self.log_prob_convention,
            q_dropout=self.q_dropout,
        )
        self.scale = RunningScale(self.scale_tau)
        self.log_prob_scale = RunningScale(self.scale_tau)  #: the BC objective's second scale (logged only)
        lr = lr_schedule(1)
        adam = _adam_kwargs(self.device)
        self.model_optimizer = th.optim.Adam(
            self.world_model.model_parameter_groups(lr, self.enc_lr_scale), lr=lr, **{**adam, **self.optimizer_kwargs}
        )
        self.pi_optimizer = th.optim.Adam(
            [{"params": list(self.world_model.pi.parameters()), "lr_scale": 1.0}], lr=lr, eps=1e-5, **adam
        )
        self.optimizer = self.model_optimizer

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            model_size=self.model_size,
            latent_dim=self.size.latent_dim,
            mlp_dim=self.size.mlp_dim,
            enc_dim=self.size.enc_dim,
            num_enc_layers=self.size.num_enc_layers,
            num_q=self.size.num_q,
            simnorm_dim=self.simnorm_dim,
            num_bins=self.num_bins,
            vmin=self.vmin,
            vmax=self.vmax,
            dropout=self.dropout,
            q_dropout=self.q_dropout,
            enc_lr_scale=self.enc_lr_scale,
            planner=self.planner,
            use_planner=self.use_planner,
            log_prob_convention=self.log_prob_convention,
            scale_tau=self.scale_tau,
            compile=self.compile,
            lr_schedule=self._dummy_schedule,
        )
        data.pop("squash_output", None)
        return data

    def set_training_mode(self, mode: bool) -> None:
        """``train(mode)`` on every module but the target Q ensemble (never in training mode).

        Collection switches modes twice per step (update, then plan); ``nn.Module.train`` walks the module
        tree through ``__setattr__`` each time (~0.4 ms for the small model), so the flags are set directly
        on a list of the modules made once.
        """
        if mode == self.training and mode == self.world_model.q_ensemble.training:
            return
        modules = self.__dict__.get("_mode_modules")
        if modules is None or modules[0] is not self.world_model:
            target = set(self.world_model.target_q_ensemble.modules())
            modules = (self.world_model, [(m, m not in target) for m in self.modules()])
            self.__dict__["_mode_modules"] = modules
        for module, follows in modules[1]:
            module.__dict__["training"] = mode and follows

    @property
    def horizon(self) -> int:
        return self.planner.horizon

    def initial_state(self, n_envs: int) -> np.ndarray:
        """The warm start of a fresh episode: zeros of shape ``(n_envs, horizon, action_dim)``."""
        return np.zeros((n_envs, self.horizon, self.action_space.shape[0]), dtype=np.float32)

    @th.no_grad()
    def act(
        self,
        obs: th.Tensor,
        warm_start: th.Tensor | None = None,
        episode_start: th.Tensor | np.ndarray | None = None,
        deterministic: bool = False,
        use_planner: bool | None = None,
    ) -> Act:
        """Decide for a batch of observations (``(n_envs, obs_dim)``), actions in [-1, 1].

        :param use_planner: plan with MPPI (``True``) or act with pi (``False``); ``None``: ``self.use_planner``
        """
        self.set_training_mode(False)  # no dropout while acting
        n_envs, action_dim = obs.shape[0], self.action_space.shape[0]
        obs = obs.float()
        if n_envs == 0:  # no rows, no decision: empty fields (as SB3's SAC returns an empty batch), nothing drawn
            empty = obs.new_zeros(0, action_dim)
            return Act(empty, empty.clone(), empty.clone(), obs.new_zeros(0, self.horizon, action_dim))
        if not (self.use_planner if use_planner is None else use_planner):
            out = self.world_model.policy(self.world_model.encode(obs))
            action = out.mean_action if deterministic else out.action
            zeros = obs.new_zeros(n_envs, self.horizon, action_dim)
            return Act(action, out.mean_action, out.log_std.exp(), zeros)
        warm_start, keep = self.plan_inputs(obs, warm_start, episode_start)
        if self._plan_fn is None:
            self.use_compiled(self.compile is True)
        assert self._plan_fn is not None
        if not deterministic:
            return self._plan_fn(self.world_model, obs, warm_start, keep, self.planner)
        if self.evaluation_protocol == "paper":  # fresh noise: the reference's eval_mode
            decision = self._plan_fn(self.world_model, obs, warm_start, keep, self.planner)
        else:  # each row planned alone on the fixed seed: identical rows get identical actions
            decisions = []
            for row in range(n_envs):
                rows = slice(row, row + 1)
                with self._fixed_rng():
                    decisions.append(
                        self._plan_fn(
                            self.world_model,
                            obs[rows],
                            warm_start[rows],
                            None if keep is None else keep[rows],
                            self.planner,
                        )
                    )
            decision = Act(*(th.cat(fields) for fields in zip(*decisions, strict=True)))
        return Act(decision.mean, decision.mean, decision.std, decision.warm_start)

    def plan_inputs(
        self, obs: th.Tensor, warm_start: th.Tensor | None, episode_start: th.Tensor | np.ndarray | None
    ) -> tuple[th.Tensor, th.Tensor | None]:
        """The warm start and its mask ``keep`` (0 where an episode starts) that :func:`planned_action` takes:
        zeros and no mask without a warm start of the batch's shape."""
        n_envs, action_dim = obs.shape[0], self.action_space.shape[0]
        if warm_start is None or warm_start.shape != (n_envs, self.horizon, action_dim):
            return obs.new_zeros(n_envs, self.horizon, action_dim), None
        # standard strides (a size-1 dim's stride varies between tensors of one shape), so the compiled
        # decision's inputs look alike at every step
        warm_start = warm_start.to(obs).clone(memory_format=th.contiguous_format)
        if episode_start is None:
            return warm_start, None
        return warm_start, 1.0 - th.as_tensor(episode_start, dtype=obs.dtype, device=obs.device).reshape(n_envs, 1, 1)

    def use_compiled(self, enabled: bool) -> None:
        """Plan with the compiled MPPI step (``torch.compile``, eager fallback) or the eager one."""
        if enabled:
            import_inductor_dependencies_quietly()
        self._plan_fn = maybe_compile(planned_action, enabled, self.device, guard_key=_plan_guard_key)

    @contextlib.contextmanager
    def _fixed_rng(self) -> Iterator[None]:
        """Run the block with the device's generator seeded to :attr:`DETERMINISTIC_PLAN_SEED`, then restore
        its state: a deterministic plan depends only on (observation, warm start, model) and leaves the
        global random stream (that training draws from) untouched."""
        device = self.device
        cuda = [device.index if device.index is not None else th.cuda.current_device()] if device.type == "cuda" else []
        with th.random.fork_rng(devices=cuda, device_type="cuda"):
            th.random.default_generator.manual_seed(self.DETERMINISTIC_PLAN_SEED)
            if cuda:
                th.cuda.default_generators[cuda[0]].manual_seed(self.DETERMINISTIC_PLAN_SEED)
            yield

    # A Box observation space: the observation is a tensor, never SB3's dict of tensors.
    def _predict(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:  # type: ignore[override]
        return self.act(observation, deterministic=deterministic).action

    def forward(self, obs: th.Tensor, deterministic: bool = False) -> th.Tensor:
        return self._predict(obs, deterministic)

    def predict(  # type: ignore[override]  # the state is the warm start, an array (SB3: a tuple of arrays)
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | np.ndarray | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Plan an action for each observation; ``state`` is the planner's warm start (see the class)."""
        self.set_training_mode(False)
        if isinstance(observation, tuple) and len(observation) == 2 and isinstance(observation[1], dict):
            raise ValueError(
                "predict() got a tuple (obs, info): you are mixing the Gymnasium API (`obs, info = env.reset()`) "
                "with the VecEnv API. Pass only the observation."
            )
        obs_tensor, vectorized_env = self.obs_to_tensor(observation)
        if isinstance(state, tuple):  # SB3 recurrent convention: a tuple of arrays
            state = state[0] if len(state) > 0 else None
        warm_start = None if state is None else th.as_tensor(np.asarray(state, dtype=np.float32), device=self.device)
        decision = self.act(cast(th.Tensor, obs_tensor), warm_start, episode_start, deterministic)  # Box: a tensor
        actions = self.unscale_action(decision.action.cpu().numpy().reshape((-1, *self.action_space.shape)))
        new_state = decision.warm_start.cpu().numpy()
        if not vectorized_env:
            actions = actions.squeeze(axis=0)
        return actions, new_state
