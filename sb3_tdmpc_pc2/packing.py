"""Packed seeds: the plan and the update of ``P`` models of one configuration as one computation.

:class:`SeedPack` stacks the policies of ``P`` :class:`~sb3_tdmpc_pc2.algorithm.TDMPCPC2` models of the same
configuration (world model, pi, target Q, S_q, and both optimisers' Adam moments) along a leading seed
dimension, and re-points each model's own tensors to its slice of the stacks. Each model stays an ordinary SB3
model: its own env, replay buffer, logger, callbacks, ``save`` and ``load``, reading and writing the shared
storage. What the pack adds is :meth:`SeedPack.plan` and :meth:`SeedPack.update`: ``torch.func.vmap`` over the
same functions a single model runs (:func:`~sb3_tdmpc_pc2.policy.planned_action`, the losses of
:mod:`sb3_tdmpc_pc2.losses`), each model's own tensors swapped in by ``torch.func.functional_call``. Gradients
are taken of the sum of the ``P`` losses (each seed's parameters get their own seed's gradient), clipped per
seed, and Adam, elementwise, runs on the stacks: the arithmetic of ``P`` separate updates, in ``P`` times fewer
(and larger) kernel calls. :meth:`SeedPack.release` ends the pack: each model gets tensors of its own again.

Random draws inside the packed plan and update come from one generator for the pack, each seed its own draws
(``randomness="different"``); ``randomness="same"`` gives every seed the draws a single model would make from
the same generator state, which is how the tests compare a packed update with ``P`` separate ones.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import torch as th
from torch.func import functional_call, vmap

from sb3_tdmpc_pc2.buffer import TrajectorySamples
from sb3_tdmpc_pc2.compile import maybe_compile
from sb3_tdmpc_pc2.losses import world_model_loss
from sb3_tdmpc_pc2.policy import Act, planned_action
from sb3_tdmpc_pc2.train_step import AdamGroup, adam_groups, adam_update, refresh_learning_rates

if TYPE_CHECKING:
    from sb3_tdmpc_pc2.update import UpdateMixin

#: The settings every model of a pack must share (besides the shapes of its spaces and its policy's sizes).
PACK_SETTINGS = (
    "n_envs",
    "batch_size",
    "gamma",
    "tau",
    "policy_objective",
    "rho",
    "consistency_coef",
    "reward_coef",
    "value_coef",
    "grad_clip_norm",
    "entropy_coef",
    "prior_coef",
    "scale_threshold",
    "min_std",
    "awac_lambda",
    "num_bins",
    "planner_config",
    "nominal_policy_prob",
)


class PackingError(ValueError):
    """Models that cannot share one computation (different settings, shapes or devices)."""


def pack_incompatibilities(models: Sequence[Any]) -> list[str]:
    """Why ``models`` cannot be packed, one line per reason (empty when they can)."""
    first = models[0]
    reasons = []
    for name in PACK_SETTINGS:
        values = [getattr(model, name, None) for model in models]
        if any(value != values[0] for value in values[1:]):
            reasons.append(f"{name} differs: {values}")
    for name, get in (
        ("observation space", lambda m: m.observation_space.shape),
        ("action space", lambda m: m.action_space.shape),
        ("policy sizes", lambda m: (m.policy.size, m.policy.num_bins, m.policy.dropout, m.policy.q_dropout)),
        ("device", lambda m: str(m.device)),
        (
            "optimiser settings",
            lambda m: [_adam_settings(o) for o in (m.policy.model_optimizer, m.policy.pi_optimizer)],
        ),
    ):
        values = [get(model) for model in models]
        if any(value != values[0] for value in values[1:]):
            reasons.append(f"{name} differs: {values}")
    if first.nominal_policy_prob != 0:
        reasons.append(
            f"nominal_policy_prob={first.nominal_policy_prob}: episodes collected by pi take no plan, so the seeds' "
            "plans would not line up (packing needs nominal_policy_prob=0)"
        )
    if type(first.policy.model_optimizer) is not th.optim.Adam or type(first.policy.pi_optimizer) is not th.optim.Adam:
        reasons.append("the optimisers are not torch.optim.Adam (the packed update steps Adam on the stacks)")
    return reasons


def _adam_settings(optimizer: th.optim.Optimizer) -> list[tuple[Any, ...]]:
    return [
        (len(g["params"]), g["betas"], g["eps"], g.get("weight_decay", 0.0), g.get("amsgrad", False))
        for g in optimizer.param_groups
    ]


class _Call(th.nn.Module):
    """A module around a model's policy, so that ``functional_call`` can swap the policy's tensors for one seed's
    slices while a function of the model runs."""

    def __init__(self, policy: th.nn.Module) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, fn: Callable[..., Any], *args: Any) -> Any:
        return fn(*args)


def _stacked_groups(groups_per_model: Sequence[list[AdamGroup]]) -> list[AdamGroup]:
    """One :class:`AdamGroup` per group whose tensors stack the models' (and whose models' tensors become views of
    those stacks)."""
    stacked = []
    for groups in zip(*groups_per_model, strict=True):
        fields: dict[str, list[th.Tensor]] = {}
        for name in ("exp_avgs", "exp_avg_sqs", "steps"):
            tensors = []
            for index in range(len(groups[0].params)):
                stack = th.stack([getattr(group, name)[index] for group in groups])
                for seed, group in enumerate(groups):
                    getattr(group, name)[index].data = stack[seed]
                tensors.append(stack)
            fields[name] = tensors
        first = groups[0]
        stacked.append(
            AdamGroup(
                params=[],  # filled by SeedPack with the parameter stacks
                exp_avgs=fields["exp_avgs"],
                exp_avg_sqs=fields["exp_avg_sqs"],
                steps=fields["steps"],
                lr=first.lr,
                beta1=first.beta1,
                beta2=first.beta2,
                eps=first.eps,
            )
        )
    return stacked


class SeedPack:
    """``P`` models of one configuration whose plans and updates run as one computation.

    Building the pack stacks the models' policy tensors and optimiser states and turns each model's tensors into
    views of its slice (``Tensor.set_``), so that everything a model does on its own (``save``, ``predict``,
    callbacks) reads and writes the values the packed computations update.

    :param models: ``TDMPCPC2``/``TDMPC2`` models of the same settings (see :func:`pack_incompatibilities`)
    :param compile: ``torch.compile`` the packed plan and update (eager fallback, as a single model's)
    :param randomness: ``"different"`` (each seed its own draws) or ``"same"`` (every seed the draws of a single
        model from the same generator state: for tests)
    """

    def __init__(self, models: Sequence[UpdateMixin], compile: bool = False, randomness: str = "different") -> None:
        if len(models) < 1:
            raise ValueError("A pack needs at least one model.")
        if randomness not in ("different", "same"):
            raise ValueError(f"randomness must be 'different' or 'same', got {randomness!r}.")
        reasons = pack_incompatibilities(models)
        if reasons:
            raise PackingError("These models cannot be packed: " + "; ".join(reasons) + ".")
        self.models = list(models)
        self.randomness = randomness
        self._released = False
        self.template = models[0]
        self._call = _Call(self.template.policy)
        # The policy's parameters and persistent buffers, stacked; the models' own tensors become views of them.
        self.state: dict[str, th.Tensor] = {}
        named = [dict(_named_tensors(model.policy)) for model in models]
        for name, tensor in named[0].items():
            stack = th.stack([tensors[name].detach() for tensors in named])
            if isinstance(tensor, th.nn.Parameter) and tensor.requires_grad:
                stack.requires_grad_(True)
            for seed, tensors in enumerate(named):
                tensors[name].data = stack.detach()[seed]
            self.state[f"policy.{name}"] = stack
        by_id = {id(tensor): f"policy.{name}" for name, tensor in named[0].items()}
        stacked_groups = []
        for opt_name in ("model_optimizer", "pi_optimizer"):
            per_model = [adam_groups(getattr(model.policy, opt_name)) for model in models]
            stacked = _stacked_groups(per_model)
            for group, first in zip(stacked, per_model[0], strict=True):
                group.params = [self.state[by_id[id(p)]] for p in first.params]
            stacked_groups.append(stacked)
        self.model_groups, self.pi_groups = stacked_groups
        world_model = self.template.policy.world_model
        self._target = [self.state[by_id[id(p)]] for p in world_model.target_q_ensemble.parameters()]
        self._online_q = [self.state[by_id[id(p)]] for p in world_model.q_ensemble.parameters()]
        device = self.template.device
        self._plan = maybe_compile(self._packed_plan, compile, device, guard_key=self._guard_key)
        self._update = maybe_compile(
            self._packed_update, compile, device, trace_autograd=True, guard_key=self._guard_key
        )

    def _guard_key(self, state: dict[str, th.Tensor], *inputs: Any) -> tuple[Any, ...]:
        """What the compiled plan and update assume besides tensor values (see ``maybe_compile``): this pack (its
        stacks, settings and optimiser groups are fixed when it is built), the modes, the inputs' layouts."""
        world_model = self.template.policy.world_model
        modes = (world_model.training, world_model.q_ensemble.training)
        layouts = tuple(
            None if t is None else (t.shape, t.stride(), t.dtype)
            for t in (inputs[0] if isinstance(inputs[0], TrajectorySamples) else inputs)
        )
        return (id(self), id(state), modes, layouts)

    @property
    def size(self) -> int:
        return len(self.models)

    def release(self) -> None:
        """End the pack: each model's tensors (policy parameters and buffers, both optimisers' state) become copies
        of their slices, its own storage again, so that it trains, saves and copies alone as an unpacked model does.
        The pack plans and updates no more."""
        for model in self.models:
            for _, tensor in _named_tensors(model.policy):
                tensor.data = tensor.data.clone()
            for optimizer in (model.policy.model_optimizer, model.policy.pi_optimizer):
                for state in optimizer.state.values():
                    for value in state.values():
                        if isinstance(value, th.Tensor):
                            value.data = value.data.clone()
        self.state, self.model_groups, self.pi_groups, self._target, self._online_q = {}, [], [], [], []
        self._released = True

    def _check_not_released(self) -> None:
        if self._released:
            raise PackingError(
                "This pack was released (SeedPack.release, or the end of Lockstep.run): its models train alone now. "
                "Build a new SeedPack of them to pack them again."
            )

    # ------------------------------------------------------------------ plan
    def plan(self, obs: th.Tensor, warm_start: th.Tensor, keep: th.Tensor | None) -> Act:
        """:func:`~sb3_tdmpc_pc2.policy.planned_action` of every seed at once.

        :param obs: (P, n_envs, obs_dim)
        :param warm_start: (P, n_envs, horizon, action_dim)
        :param keep: (P, n_envs, 1, 1), 0 where an episode starts, or ``None``
        :return: an :class:`~sb3_tdmpc_pc2.policy.Act` of tensors with a leading seed dimension
        """
        self._check_not_released()
        for model in self.models:
            model.policy.set_training_mode(False)
        return Act(*self._plan(self.state, obs, warm_start, keep))

    def _packed_plan(
        self, state: dict[str, th.Tensor], obs: th.Tensor, warm_start: th.Tensor, keep: th.Tensor | None
    ) -> tuple[th.Tensor, ...]:
        world_model, config = self.template.policy.world_model, self.template.planner_config

        def one(seed_state: dict[str, th.Tensor], o: th.Tensor, w: th.Tensor, k: th.Tensor | None) -> tuple:
            return tuple(functional_call(self._call, seed_state, (planned_action, world_model, o, w, k, config)))

        in_dims = (0, 0, 0, None if keep is None else 0)
        with th.no_grad():
            return vmap(one, in_dims=in_dims, randomness=self.randomness)(state, obs, warm_start, keep)

    # ------------------------------------------------------------------ update
    def update(self, data: Sequence[TrajectorySamples]) -> list[dict[str, th.Tensor]]:
        """One update of every seed, each on its own batch; the statistics of each (as a single model's)."""
        self._check_not_released()
        template = self.template
        for model in self.models:
            model.policy.set_training_mode(True)
        refresh_learning_rates(template.policy.model_optimizer, self.model_groups)
        refresh_learning_rates(template.policy.pi_optimizer, self.pi_groups)
        batch = TrajectorySamples(*(th.stack(fields) for fields in zip(*data, strict=True)))
        with th.no_grad():
            stats = self._update(self.state, batch)
        return [{key: value[seed] for key, value in stats.items()} for seed in range(self.size)]

    def _packed_update(self, state: dict[str, th.Tensor], batch: TrajectorySamples) -> dict[str, th.Tensor]:
        template = self.template
        randomness = self.randomness
        world_model = template.policy.world_model

        def model_loss(seed_state: dict[str, th.Tensor], data: TrajectorySamples) -> tuple[th.Tensor, Any]:
            def loss() -> tuple[th.Tensor, Any]:
                wm = world_model_loss(world_model, *template._world_model_loss_args(data))
                return wm.total, wm

            return functional_call(self._call, seed_state, (loss,))

        with th.enable_grad():
            total, wm = vmap(model_loss, randomness=randomness)(state, batch)
            params = [p for group in self.model_groups for p in group.params]
            grads = th.autograd.grad(total.sum(), params, allow_unused=True, materialize_grads=True)
        grad_norm = self._clip_and_step(self.model_groups, grads)
        latents = wm.latents.detach()

        def pi_loss(seed_state: dict[str, th.Tensor], z: th.Tensor, data: TrajectorySamples) -> tuple[th.Tensor, Any]:
            def loss() -> tuple[th.Tensor, Any]:
                pi = template._policy_objective_loss(z, data, template._objective)
                return pi.total, pi._replace(stats=pi.stats or {})  # vmap returns tensors, not None

            return functional_call(self._call, seed_state, (loss,))

        with th.enable_grad():
            pi_total, pi = vmap(pi_loss, randomness=randomness)(state, latents, batch)
            params = [p for group in self.pi_groups for p in group.params]
            grads = th.autograd.grad(pi_total.sum(), params, allow_unused=True, materialize_grads=True)
        pi_grad_norm = self._clip_and_step(self.pi_groups, grads)
        th._foreach_lerp_(self._target, [p.detach() for p in self._online_q], template.tau)
        stats = template._update_stats(wm, grad_norm, pi, pi_grad_norm)
        return {key: value.detach() for key, value in stats.items()}

    def _clip_and_step(self, groups: list[AdamGroup], grads: Sequence[th.Tensor]) -> th.Tensor:
        """Clip each seed's gradients by its own norm, then one Adam step of every group on the stacks (elementwise:
        each seed's slice gets the step a single model's Adam takes)."""
        size = self.size
        norms = th.stack([th.linalg.vector_norm(grad.reshape(size, -1), dim=1) for grad in grads], dim=1)
        total = th.linalg.vector_norm(norms, dim=1)  # (P,)
        coef = (self.template.grad_clip_norm / (total + 1e-6)).clamp(max=1.0)
        start = 0
        with th.no_grad():
            for group in groups:
                count = len(group.params)
                clipped = [
                    grad * coef.reshape(size, *([1] * (grad.dim() - 1))) for grad in grads[start : start + count]
                ]
                stacked_adam_step(group, clipped)
                start += count
        return total


def stacked_adam_step(group: AdamGroup, grads: Sequence[th.Tensor]) -> None:
    """:func:`~sb3_tdmpc_pc2.train_step.adam_step` on stacked tensors (in place). The step counts are ``(P,)``, one
    per seed (each model's optimiser state), and equal: the seeds of a pack take their updates together, so the
    bias corrections are the first seed's scalars, as a single model's Adam computes them."""
    for param, grad, exp_avg, exp_avg_sq, steps in zip(
        group.params, grads, group.exp_avgs, group.exp_avg_sqs, group.steps, strict=True
    ):
        steps.add_(1.0)
        adam_update(group, param.detach(), grad, exp_avg, exp_avg_sq, steps[0])


def _named_tensors(module: th.nn.Module) -> list[tuple[str, th.Tensor]]:
    """Every parameter and persistent buffer of ``module`` by its state name (parameters first), each tensor once.

    Non-persistent buffers (the two-hot bin centres, S_q's quantile levels) are constants of the configuration: they
    stay the template's own, unstacked, so that e.g. the two-hot expectation ``softmax(logits) @ bins`` stays a
    matrix-vector product under ``vmap`` (with stacked bins it became a slow batched one, ten times the time)."""
    persistent = set(module.state_dict(keep_vars=True))
    buffers = [(name, tensor) for name, tensor in module.named_buffers(remove_duplicate=True) if name in persistent]
    return [*module.named_parameters(remove_duplicate=True), *buffers]
