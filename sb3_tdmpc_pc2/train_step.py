"""The whole update as one function of tensors: both losses, their gradients, clipping, both Adam steps and
the target update, for ``torch.compile`` to trace as a single graph.

The eager update (:meth:`TDMPCPC2._update`) runs autograd's ``backward``, ``clip_grad_norm_`` and
``torch.optim.Adam`` one call at a time; for the small models a CPU trains, those calls and the
guards of each compiled loss cost more than the arithmetic. Here the gradients come from
``torch.autograd.grad`` (traced with ``torch._dynamo.config.trace_autograd_ops``), and clipping and
Adam are written out over the optimisers' own state tensors, so ``save``/``load`` and a later eager
update see the same moments and step counts. The arithmetic is the eager path's: the same losses, the
same draws in the same order, and Adam as ``torch.optim.Adam`` computes it, within float rounding.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import torch as th

#: Optimiser settings the fused Adam reproduces; any other (amsgrad, weight decay, ...) keeps the eager update.
SUPPORTED_ADAM_DEFAULTS = {"amsgrad": False, "maximize": False, "weight_decay": 0.0, "differentiable": False}


@dataclass
class AdamGroup:
    """One parameter group of a ``torch.optim.Adam``, with its state tensors (shared with the optimiser)."""

    params: list[th.Tensor]
    exp_avgs: list[th.Tensor]
    exp_avg_sqs: list[th.Tensor]
    steps: list[th.Tensor]
    lr: th.Tensor  #: 0-d, refreshed from the group's ``lr`` before each burst of updates
    beta1: float
    beta2: float
    eps: float


def fused_adam_supported(optimizer: th.optim.Optimizer) -> bool:
    """Whether :func:`adam_groups` can stand in for ``optimizer`` (a plain Adam without extras)."""
    if type(optimizer) is not th.optim.Adam:
        return False
    for group in optimizer.param_groups:
        if any(group.get(key, value) != value for key, value in SUPPORTED_ADAM_DEFAULTS.items()):
            return False
        if isinstance(group.get("lr"), th.Tensor) or isinstance(group["betas"][0], th.Tensor):
            return False
    return True


def adam_groups(optimizer: th.optim.Adam) -> list[AdamGroup]:
    """The groups of ``optimizer`` with their state, creating the state as ``Adam.step`` would (zeros, step 0)."""
    groups = []
    for group in optimizer.param_groups:
        params = [p for p in group["params"]]
        for p in params:
            state = optimizer.state[p]
            if len(state) == 0:
                state["step"] = th.zeros((), dtype=th.float32, device=p.device)
                state["exp_avg"] = th.zeros_like(p, memory_format=th.preserve_format)
                state["exp_avg_sq"] = th.zeros_like(p, memory_format=th.preserve_format)
        states = [optimizer.state[p] for p in params]
        device = params[0].device if params else th.device("cpu")
        groups.append(
            AdamGroup(
                params=params,
                exp_avgs=[s["exp_avg"] for s in states],
                exp_avg_sqs=[s["exp_avg_sq"] for s in states],
                steps=[s["step"] for s in states],
                lr=th.tensor(float(group["lr"]), dtype=th.float32, device=device),
                beta1=float(group["betas"][0]),
                beta2=float(group["betas"][1]),
                eps=float(group["eps"]),
            )
        )
    return groups


def refresh_learning_rates(optimizer: th.optim.Optimizer, groups: Sequence[AdamGroup]) -> None:
    """Copy each param group's current ``lr`` (set by the schedule) into its group's 0-d tensor."""
    for group, fused in zip(optimizer.param_groups, groups, strict=True):
        fused.lr.fill_(float(group["lr"]))


def clip_grads(grads: Sequence[th.Tensor], max_norm: float) -> tuple[list[th.Tensor], th.Tensor]:
    """``clip_grad_norm_`` on a list of gradients: the scaled gradients and the total norm before clipping."""
    total = th.linalg.vector_norm(th.stack([th.linalg.vector_norm(g) for g in grads]))
    coef = (max_norm / (total + 1e-6)).clamp(max=1.0)
    return [g * coef for g in grads], total


def adam_step(group: AdamGroup, grads: Sequence[th.Tensor]) -> None:
    """One ``torch.optim.Adam`` step of ``group`` (in place), as the optimiser computes it."""
    for param, grad, exp_avg, exp_avg_sq, step in zip(
        group.params, grads, group.exp_avgs, group.exp_avg_sqs, group.steps, strict=True
    ):
        step.add_(1.0)
        adam_update(group, param, grad, exp_avg, exp_avg_sq, step)


def adam_update(
    group: AdamGroup, param: th.Tensor, grad: th.Tensor, exp_avg: th.Tensor, exp_avg_sq: th.Tensor, step: th.Tensor
) -> None:
    """Adam's update of one tensor (in place) after its step count was advanced to ``step`` (0-d)."""
    beta1, beta2 = group.beta1, group.beta2
    exp_avg.lerp_(grad, 1.0 - beta1)
    exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1.0 - beta2)
    bias_correction1 = 1.0 - th.pow(beta1, step)
    bias_correction2_sqrt = (1.0 - th.pow(beta2, step)).sqrt()
    step_size = group.lr / bias_correction1
    denom = exp_avg_sq.sqrt().div_(bias_correction2_sqrt).add_(group.eps)
    param.sub_(exp_avg / denom * step_size)


def gradient_step(
    loss_fn: Callable[[], tuple[th.Tensor, Any]], groups: Sequence[AdamGroup], max_norm: float
) -> tuple[Any, th.Tensor]:
    """Evaluate ``loss_fn() -> (loss, aux)``, take its gradient, clip it and apply Adam to ``groups``.

    :return: ``aux`` and the gradient norm before clipping
    """
    params = [p for group in groups for p in group.params]
    with th.enable_grad():
        loss, aux = loss_fn()
        grads = th.autograd.grad(loss, params, allow_unused=True, materialize_grads=True)
    clipped, norm = clip_grads(grads, max_norm)
    start = 0
    with th.no_grad():
        for group in groups:
            adam_step(group, clipped[start : start + len(group.params)])
            start += len(group.params)
    return aux, norm
