"""Numerical building blocks of TD-MPC2 / TD-M(PC)^2: symlog, two-hot, SimNorm, log-probs, running scale.

Conventions follow the reference implementation exactly (see ``test_vectors.json`` in the project's
reference material); each function says where it departs from the textbook form.
"""

from __future__ import annotations

import math

import torch as th
import torch.nn.functional as F
from torch import nn

LOG_2PI = math.log(2.0 * math.pi)


def symlog(x: th.Tensor) -> th.Tensor:
    """Symmetric log: ``sign(x) * log(1 + |x|)``."""
    return th.sign(x) * th.log1p(th.abs(x))


def symexp(x: th.Tensor) -> th.Tensor:
    """Inverse of :func:`symlog`: ``sign(x) * (exp(|x|) - 1)``."""
    return th.sign(x) * th.expm1(th.abs(x))


def bin_centers(num_bins: int, vmin: float, vmax: float, device: th.device | str | None = None) -> th.Tensor:
    """The ``num_bins`` support points of the discrete regression, evenly spaced in symlog space."""
    return th.linspace(vmin, vmax, num_bins, device=device)


def _two_hot_bins(x: th.Tensor, num_bins: int, vmin: float, vmax: float) -> tuple[th.Tensor, th.Tensor]:
    """The lower bin index of each scalar of ``x`` (symlog, clamped to ``[vmin, vmax]``) and the weight of
    the bin above it, both of shape ``(*x.shape, 1)``."""
    bin_size = (vmax - vmin) / (num_bins - 1)
    position = (th.clamp(symlog(x), vmin, vmax) - vmin) / bin_size
    lower = th.floor(position).clamp(max=num_bins - 1)
    return lower.long().unsqueeze(-1), (position - lower).unsqueeze(-1)


def two_hot(x: th.Tensor, num_bins: int, vmin: float, vmax: float) -> th.Tensor:
    """Encode scalars as two-hot vectors over ``num_bins`` bins in symlog space.

    :param x: values of shape ``(..., 1)`` or ``(...)``
    :return: weights of shape ``(..., num_bins)`` that sum to 1; ``symlog(x)`` is clamped to ``[vmin, vmax]``.
    """
    if x.shape[-1:] == (1,):
        x = x.squeeze(-1)
    lower, upper_weight = _two_hot_bins(x, num_bins, vmin, vmax)
    out = th.zeros(*x.shape, num_bins, dtype=x.dtype, device=x.device)
    out.scatter_(-1, lower, 1.0 - upper_weight)
    # At the top bin the upper weight is exactly 0; clamping keeps the index in range.
    out.scatter_add_(-1, (lower + 1).clamp(max=num_bins - 1), upper_weight)
    return out


def two_hot_inv(logits: th.Tensor, bins: th.Tensor) -> th.Tensor:
    """Decode logits over ``bins`` to scalars: ``symexp(sum(softmax(logits) * bins))``, shape ``(..., 1)``."""
    return symexp(F.softmax(logits, dim=-1) @ bins).unsqueeze(-1)


def soft_cross_entropy(logits: th.Tensor, target: th.Tensor, num_bins: int, vmin: float, vmax: float) -> th.Tensor:
    """Cross-entropy between predicted logits and the two-hot encoding of scalar targets, shape ``(..., 1)``
    (targets broadcast against the logits' leading dimensions).

    ``-sum_i twohot_i log_softmax_i`` is computed as ``logsumexp(logits) - (1 - w) logits[k] - w logits[k+1]``
    (the two-hot weights sum to 1), which reads the two bins instead of forming the dense target and the
    whole log-softmax.
    """
    if target.shape[-1:] == (1,):
        target = target.squeeze(-1)
    lower, upper_weight = _two_hot_bins(target, num_bins, vmin, vmax)
    shape = (*logits.shape[:-1], 1)
    lower, upper_weight = lower.expand(shape), upper_weight.expand(shape)
    # At the top bin the upper weight is exactly 0; clamping keeps the index in range.
    picked = th.lerp(logits.gather(-1, lower), logits.gather(-1, (lower + 1).clamp(max=num_bins - 1)), upper_weight)
    return th.logsumexp(logits, dim=-1, keepdim=True) - picked


def simnorm(x: th.Tensor, group_size: int = 8) -> th.Tensor:
    """Simplicial normalisation: softmax within consecutive groups of ``group_size`` features.

    Written out (exp of the shifted values over the group sum) because ``F.softmax`` over a last
    dimension of 8 is several times slower on CPU; the per-group max shift keeps it exact.
    """
    shape = x.shape
    groups = x.reshape(*shape[:-1], -1, group_size)
    e = th.exp(groups - groups.amax(-1, keepdim=True).detach())
    return (e / e.sum(-1, keepdim=True)).reshape(shape)


class SimNorm(nn.Module):
    """:func:`simnorm` as a module."""

    def __init__(self, group_size: int = 8) -> None:
        super().__init__()
        self.group_size = group_size

    def forward(self, x: th.Tensor) -> th.Tensor:
        return simnorm(x, self.group_size)

    def extra_repr(self) -> str:
        return f"group_size={self.group_size}"


def gaussian_log_prob(eps: th.Tensor, log_std: th.Tensor, convention: str = "reference") -> th.Tensor:
    """Log-density of a diagonal Gaussian at standardised residual ``eps``, shape ``(..., 1)``.

    ``convention="reference"`` (the default) is the one of the TD-MPC2 release that TD-M(PC)^2 forked and
    with which the paper's numbers were produced: ``d * (sum_i(-eps_i^2 / 2 - log_std_i) - log(2 pi) / 2)``
    with ``d`` the action dimension, i.e. the residual is multiplied by ``d``.
    ``convention="textbook"`` is the usual ``sum_i(-eps_i^2 / 2 - log_std_i) - d / 2 * log(2 pi)``.
    """
    residual = (-0.5 * eps.pow(2) - log_std).sum(-1, keepdim=True)
    d = eps.shape[-1]
    if convention == "reference":
        return d * (residual - 0.5 * LOG_2PI)
    if convention == "textbook":
        return residual - 0.5 * d * LOG_2PI
    raise ValueError(f"Unknown log-prob convention {convention!r}; use 'reference' or 'textbook'.")


def tanh_log_det_jacobian(squashed: th.Tensor) -> th.Tensor:
    """``sum_i log(relu(1 - a_i^2) + 1e-6)`` for ``a = tanh(u)``, the correction subtracted from log-probs."""
    return th.log(F.relu(1.0 - squashed.pow(2)) + 1e-6).sum(-1, keepdim=True)


def squashed_log_std(raw: th.Tensor, log_std_min: float = -10.0, log_std_max: float = 2.0) -> th.Tensor:
    """Map an unbounded network output to ``[log_std_min, log_std_max]`` through tanh."""
    return log_std_min + 0.5 * (log_std_max - log_std_min) * (th.tanh(raw) + 1.0)


def episode_discount(episode_length: int) -> float:
    """TD-MPC2's discount rule: ``frac = L / 5``, ``gamma = clip((frac - 1) / frac, 0.95, 0.995)``."""
    if episode_length <= 0:
        raise ValueError(f"episode_length must be positive, got {episode_length}.")
    frac = episode_length / 5.0
    return float(min(max((frac - 1.0) / frac, 0.95), 0.995))


def quantiles(x: th.Tensor, q: th.Tensor) -> th.Tensor:
    """``torch.quantile(x, q, dim=0)`` (linear interpolation between order statistics), from a sort and a gather:
    the same values, with ops that ``vmap`` batches (``torch.quantile`` has no batching rule)."""
    ranks = q * (x.shape[0] - 1)
    below = ranks.floor()
    ordered = x.sort(dim=0).values
    low, high = ordered[below.long()], ordered[ranks.ceil().long()]
    return th.lerp(low, high, (ranks - below).reshape(-1, *([1] * (x.dim() - 1))))


class RunningScale(nn.Module):
    """Running estimate of the Q-value scale ``S_q`` (the 5-95 percentile range, floored at 1).

    ``update(x)``: ``S_q <- lerp(S_q, max(P95(x) - P5(x), 1), tau)`` with percentiles over the batch
    (linear interpolation between order statistics, as ``torch.quantile``). The value is a buffer, so it
    is saved with the policy's ``state_dict``.
    """

    value: th.Tensor
    _quantiles: th.Tensor

    def __init__(self, tau: float = 0.01) -> None:
        super().__init__()
        self.tau = tau
        self.register_buffer("value", th.ones(()))
        self.register_buffer("_quantiles", th.tensor([0.05, 0.95]), persistent=False)

    @th.no_grad()
    def update(self, x: th.Tensor) -> None:
        low, high = quantiles(x.detach().reshape(x.shape[0], -1).float(), self._quantiles).mean(-1)
        # lerp, then fill_: the in-place lerp_ has no vmap batching rule (a packed update looped over the seeds and
        # torch warned of it); the out-of-place lerp runs the same kernel, so the value is bit-identical
        self.value.fill_(th.lerp(self.value, th.clamp(high - low, min=1.0), self.tau))

    def forward(self, x: th.Tensor) -> th.Tensor:
        return x / self.value

    def extra_repr(self) -> str:
        return f"tau={self.tau}"
