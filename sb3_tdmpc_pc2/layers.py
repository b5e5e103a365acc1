"""Network layers: the LayerNorm + Mish block, MLPs built from it, and a vectorised Q ensemble."""

from __future__ import annotations

import math
from typing import Any

import torch as th
import torch.nn.functional as F
from torch import nn

from sb3_tdmpc_pc2.math import SimNorm, simnorm

# With e = exp(x) and r = 1 / ((e + 1)^2 + 1):  tanh(softplus(x)) = 1 - 2 r,  so  mish(x) = x - 2 x r,
# and  d mish / dx = 1 - 2 r + 4 x e (e + 1) r^2.  One exp and a few in-place passes; the clamp at 20
# keeps e (e + 1) finite, and beyond it tanh(softplus(x)) = 1 in float32 anyway.


def _mish_parts(x: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """``(e, r)`` of the identity above."""
    e = x.clamp(max=20.0).exp_()
    r = (e + 1.0).square_().add_(1.0).reciprocal_()
    return e, r


class _MishFunction(th.autograd.Function):
    """Mish from a single exp, with its derivative formed in the forward pass (``aten::mish`` is ~3x
    slower on CPU, and saving the derivative makes the backward a single multiply)."""

    @staticmethod
    def forward(ctx: Any, x: th.Tensor) -> th.Tensor:
        e, r = _mish_parts(x)
        out = th.addcmul(x, x, r, value=-2.0)
        derivative = e.add_(e.square()).mul_(r).mul_(r).mul_(x)  # x e (e + 1) r^2
        derivative = derivative.mul_(4.0).add_(r.mul_(-2.0).add_(1.0))
        ctx.save_for_backward(derivative)
        return out

    @staticmethod
    def backward(ctx: Any, grad: th.Tensor) -> th.Tensor:
        (derivative,) = ctx.saved_tensors
        return grad * derivative


def mish(x: th.Tensor) -> th.Tensor:
    """``x * tanh(softplus(x))``, equal to ``F.mish`` within float rounding, faster on CPU."""
    if th.compiler.is_compiling():
        # Inductor fuses the plain formula and derives its backward itself; a custom autograd.Function
        # would also keep the compiled update out of AOTAutograd's cache (a warm start retraces it).
        e = x.clamp(max=20.0).exp()
        return x - 2.0 * x * ((e + 1.0).square() + 1.0).reciprocal()
    if th.is_grad_enabled():
        if x.requires_grad:
            return _MishFunction.apply(x)
        # Inside a packed update (vmap) a tensor that autograd tracks need not say so: no in-place steps here.
        e = x.clamp(max=20.0).exp()
        return x - 2.0 * x * ((e + 1.0).square() + 1.0).reciprocal()
    # No clamp needed here: an overflow to inf gives r = 0, i.e. mish(x) = x, as it should.
    e = th.exp(x).add_(1.0)
    r = (e * e).add_(1.0).reciprocal_()  # e * e, not square_: vmap (a packed plan) has no batching rule for it
    return th.addcmul(x, x, r, value=-2.0)


#: Standard deviations of margin in the number of Geometric gaps drawn per dropout call. The gaps cover
#: the whole tensor unless a Binomial(n, p) count exceeds its mean by more than this many standard
#: deviations (plus 64), a probability below 1e-30 per call; the count is static, so torch.compile traces it.
_GAP_MARGIN_SIGMAS = 12.0


def _sparse_keep_multiplier(n: int, p: float, dtype: th.dtype, device: th.device) -> th.Tensor:
    """``(n,)`` of ``1 / (1 - p)`` with each entry independently set to 0 with probability ``p``.

    The gaps between consecutive dropped entries of a Bernoulli(p) sequence are Geometric(p), so drawing
    a fixed number of gaps costs about ``p * n`` draws instead of one per entry; positions past the end
    fall on a sentinel slot that is cut off. Static shapes and no host synchronisation, so the same code
    runs eagerly and inside one ``torch.compile`` graph, with the same draws (``fallback_random``).
    """
    expected = n * p
    count = int(expected + _GAP_MARGIN_SIGMAS * math.sqrt(expected + 1.0)) + 64
    # Geometric(p) draws as ``Tensor.geometric_`` makes them (ceil(log(u) / log1p(-p)) of one uniform double
    # each, the same values and generator state); compiled, ``geometric`` has no C++ shim and would go
    # through Python on every call. Doubles: the integer sums are exact to 2^53.
    # th.rand, not empty().uniform_(): the same draws, and a packed update (vmap) can give each seed its own.
    uniform = th.rand(count, dtype=th.float64, device=device)
    gaps = th.ceil(th.log(uniform) / math.log1p(-p))
    positions = gaps.cumsum(0).sub(1.0).clamp(max=float(n)).long()
    keep = th.full((n + 1,), 1.0 / (1.0 - p), dtype=dtype, device=device)
    return keep.index_fill(0, positions, 0.0)[:n]


def dropout(x: th.Tensor, p: float, training: bool = True) -> th.Tensor:
    """Inverted dropout, as ``F.dropout`` (each entry zeroed with probability ``p``, the rest scaled by
    ``1 / (1 - p)``); the gradient passes through the same mask.

    On CPU the dropped entries are drawn sparsely, one Geometric draw per dropped entry
    (:func:`_sparse_keep_multiplier`; ``F.dropout``'s per-entry Bernoulli draws dominate the Q ensemble's
    first layer there); on other devices from one uniform draw per entry. Entries are taken in ``x``'s
    logical (row-major) order.
    """
    if not training or p == 0.0:
        return x
    if x.device.type == "cpu":
        keep = _sparse_keep_multiplier(x.numel(), p, x.dtype, x.device).view(x.shape)
    else:
        keep = th.rand_like(x).ge_(p).mul_(1.0 / (1.0 - p))
    return x * keep


def affine(x: th.Tensor, weight: th.Tensor, bias: th.Tensor | None) -> th.Tensor:
    """``F.linear(x, weight, bias)``. Compiled for a CPU, the matmul and the bias add stay apart: Inductor would
    make them one ``addmm``, which first copies the broadcast bias into its output (an expand and a copy per
    layer, 68 in a cpu_small plan), while a separate add fuses into the LayerNorm or activation that follows
    (a cpu_small plan is ~10 % faster). Eager code keeps ``F.linear``."""
    if bias is None or not th.compiler.is_compiling() or x.device.type != "cpu":
        return F.linear(x, weight, bias)
    return th.matmul(x, weight.t()) + bias


def batched_affine(bias: th.Tensor, x: th.Tensor, weight: th.Tensor) -> th.Tensor:
    """``th.baddbmm(bias, x, weight)``, split like :func:`affine` when compiled for a CPU."""
    if not th.compiler.is_compiling() or x.device.type != "cpu":
        return th.baddbmm(bias, x, weight)
    return th.bmm(x, weight) + bias


class Linear(nn.Linear):
    """``nn.Linear`` through :func:`affine` (the same parameters and state-dict keys)."""

    def forward(self, x: th.Tensor) -> th.Tensor:
        return affine(x, self.weight, self.bias)


class Mish(nn.Module):
    """:func:`mish` as a module."""

    def forward(self, x: th.Tensor) -> th.Tensor:
        return mish(x)


class NormedLinear(Linear):
    """Linear -> (Dropout) -> LayerNorm -> activation, the block every TD-MPC2 network is made of."""

    def __init__(
        self, in_features: int, out_features: int, activation: nn.Module | None = None, dropout: float = 0.0
    ) -> None:
        super().__init__(in_features, out_features)
        self.dropout = nn.Dropout(dropout) if dropout > 0 else None
        self.ln = nn.LayerNorm(out_features)
        self.activation = activation if activation is not None else Mish()

    def post(self, x: th.Tensor) -> th.Tensor:
        """Everything after the affine map: (dropout), LayerNorm, activation."""
        if self.dropout is not None:
            x = self.dropout(x)
        return self.activation(self.ln(x))

    def forward(self, x: th.Tensor) -> th.Tensor:
        return self.post(super().forward(x))


def mlp(
    in_dim: int, hidden_dims: list[int], out_dim: int, simnorm_dim: int | None = None, dropout: float = 0.0
) -> nn.Sequential:
    """Hidden :class:`NormedLinear` blocks, then a plain Linear output, or Linear -> LayerNorm -> SimNorm
    when ``simnorm_dim`` is given. ``dropout`` applies to the first block only."""
    dims = [in_dim, *hidden_dims]
    layers: list[nn.Module] = [
        NormedLinear(dims[i], dims[i + 1], dropout=dropout if i == 0 else 0.0) for i in range(len(hidden_dims))
    ]
    if simnorm_dim is not None:
        layers.append(NormedLinear(dims[-1], out_dim, activation=SimNorm(simnorm_dim)))
    else:
        layers.append(Linear(dims[-1], out_dim))
    return nn.Sequential(*layers)


def init_weights(module: nn.Module) -> None:
    """TD-MPC2 initialisation: truncated-normal(0.02) weights, zero biases (LayerNorm stays 1/0)."""
    if isinstance(module, nn.Linear):
        nn.init.trunc_normal_(module.weight, std=0.02)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, EnsembleMLP):
        for weight, bias in zip(module.weights, module.biases, strict=True):
            nn.init.trunc_normal_(weight, std=0.02)
            nn.init.zeros_(bias)


class EnsembleMLP(nn.Module):
    """``num_members`` MLPs of identical shape (NormedLinear blocks, plain Linear output) held as stacked
    parameters and evaluated with batched matrix multiplies: no Python loop over members.

    ``dropout`` applies to the first layer's units while the module is in training mode, or at every call
    with ``dropout_always=True`` (the reference's Q heads, see ``TDMPCPolicy``'s ``q_dropout``).

    All members read the same input, so the first layer is a single matmul against the members'
    concatenated weights (stored as ``(in, members, out)`` so that concatenating is a free view); later
    layers, stored ``(members, in, out)``, are one ``baddbmm`` each. ``forward(x, members=idx)``
    evaluates only the selected members (an index tensor, so no host synchronisation).
    """

    def __init__(
        self,
        num_members: int,
        in_dim: int,
        hidden_dims: list[int],
        out_dim: int,
        dropout: float = 0.0,
        dropout_always: bool = False,
    ):
        super().__init__()
        self.num_members = num_members
        dims = [in_dim, *hidden_dims, out_dim]
        self.dims = dims
        self.weights = nn.ParameterList(
            [nn.Parameter(th.empty(dims[0], num_members, dims[1]))]
            + [nn.Parameter(th.empty(num_members, dims[i], dims[i + 1])) for i in range(1, len(dims) - 1)]
        )
        self.biases = nn.ParameterList(
            [nn.Parameter(th.zeros(num_members, 1, dims[i + 1])) for i in range(len(dims) - 1)]
        )
        self.ln_weights = nn.ParameterList([nn.Parameter(th.ones(num_members, 1, d)) for d in hidden_dims])
        self.ln_biases = nn.ParameterList([nn.Parameter(th.zeros(num_members, 1, d)) for d in hidden_dims])
        self.dropout = dropout
        self.dropout_always = dropout_always
        for i, weight in enumerate(self.weights):  # nn.Linear-like init; init_weights() applies TD-MPC2's
            bound = 1.0 / math.sqrt(dims[i])
            nn.init.uniform_(weight, -bound, bound)

    def member_weight(self, layer: int, member: int) -> th.Tensor:
        """The ``(in, out)`` weight of one member's layer."""
        return self.weights[layer][:, member] if layer == 0 else self.weights[layer][member]

    def zero_output_layer(self) -> None:
        with th.no_grad():
            self.weights[-1].zero_()
            self.biases[-1].zero_()

    def forward(self, x: th.Tensor, members: th.Tensor | None = None, detach_params: bool = False) -> th.Tensor:
        """Evaluate members on a shared input.

        :param x: input of shape ``(..., in_dim)``
        :param members: indices of the members to evaluate (all when ``None``)
        :param detach_params: use detached parameters (gradients still flow to ``x``)
        :return: outputs of shape ``(num_selected, ..., out_dim)``
        """
        lead = x.shape[:-1]
        x = x.reshape(-1, x.shape[-1])

        def param(p: th.Tensor, dim: int = 0) -> th.Tensor:
            p = p if members is None else p.index_select(dim, members)
            return p.detach() if detach_params else p

        def normalize(h: th.Tensor, i: int) -> th.Tensor:
            h = th.addcmul(param(self.ln_biases[i]), F.layer_norm(h, h.shape[-1:]), param(self.ln_weights[i]))
            return mish(h)

        w0, b0 = param(self.weights[0], dim=1), param(self.biases[0])
        n = w0.shape[1]
        # (N, in) @ (in, n * out) -> (n, N, out)
        h = (x @ w0.reshape(x.shape[-1], -1)).reshape(x.shape[0], n, -1).transpose(0, 1) + b0
        if self.dropout > 0 and (self.training or self.dropout_always):
            h = dropout(h, self.dropout)
        h = normalize(h, 0)
        for i in range(1, len(self.weights)):
            h = batched_affine(param(self.biases[i]), h, param(self.weights[i]))
            if i < len(self.ln_weights):
                h = normalize(h, i)
        return h.reshape(n, *lead, h.shape[-1])

    def extra_repr(self) -> str:
        always = ", dropout_always=True" if self.dropout_always else ""
        return f"num_members={self.num_members}, dims={self.dims}, dropout={self.dropout}{always}"


__all__ = [
    "EnsembleMLP",
    "Linear",
    "Mish",
    "NormedLinear",
    "affine",
    "batched_affine",
    "SimNorm",
    "init_weights",
    "mish",
    "mlp",
    "simnorm",
]
