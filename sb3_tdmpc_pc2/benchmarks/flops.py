"""Canonical FLOP counts of planning and of one update: the work the method needs when computed plainly.

Only dense matrix multiplication is counted (every ``Linear`` layer and every Q-ensemble layer):
``2 * in * out`` FLOPs per row (one multiply-add = 2 FLOPs). Bias adds, LayerNorm, Mish, SimNorm,
softmax, two-hot decoding, the MPPI statistics and the optimiser are *excluded*: the compute limit
these counts feed is ``FLOPs / dense matmul throughput``, so any elementwise work shows up as
measured time above that limit.

Backward convention (per ``Linear`` layer and row): the weight gradient costs one forward
(``2 * in * out``) and the input gradient one more, counted only where an input gradient is needed.
It is not needed by the first layer of a network whose input is data or detached: the online
encoder (reads observations) and pi in the policy update (reads detached latents). Every other
layer of a trained network costs ``2x`` its forward in the backward pass (the usual "backward ~ 2x
forward"). The Q heads in the policy update are frozen: their backward is the input gradient only
(``1x`` forward, every layer, since the action input comes from pi).

Plan, per environment and per call (``H`` horizon, ``N`` samples, ``P`` pi trajectories, ``I``
iterations)::

    enc(1) + P * (H * pi + (H - 1) * dyn) + I * N * (H * (dyn + rew) + pi + 2 * Q)

Update (batch ``B`` windows of ``H + 1`` steps, ``K`` = num_q heads, ``f`` = forward, ``b`` = backward)::

    f(enc, H*B)                       targets z'_t = h(s_{t+1}), no grad
    f(pi, H*B) + 2 f(Q, H*B)          TD target: a' ~ pi(z'), min of 2 target heads
    f+b(enc, B)                       z_0 = h(s_0) (no input gradient)
    f+b(dyn, H*B) + f+b(rew, H*B)     latent rollout and reward
    K * f+b(Q, H*B)                   value loss over every head
    f+b(pi, H*B) + 2 (f + b_in)(Q, H*B)   policy update, Q frozen
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from sb3_tdmpc_pc2.planner import PlannerConfig
from sb3_tdmpc_pc2.world_model import ModelSize, WorldModel

#: (in_features, out_features) of each matmul of one network, in order
Layers = tuple[tuple[int, int], ...]


def mlp_layers(in_dim: int, hidden_dims: list[int], out_dim: int) -> Layers:
    """The matmul shapes of an MLP ``in_dim -> hidden_dims... -> out_dim``."""
    dims = [in_dim, *hidden_dims, out_dim]
    return tuple((dims[i], dims[i + 1]) for i in range(len(dims) - 1))


def forward_flops(layers: Layers, rows: int) -> int:
    """Matmul FLOPs of a forward pass of ``rows`` inputs: ``rows * sum(2 * in * out)``."""
    return rows * sum(2 * i * o for i, o in layers)


def backward_flops(layers: Layers, rows: int, weight_grad: bool = True, first_input_grad: bool = True) -> int:
    """Matmul FLOPs of a backward pass: weight gradients (if trained) plus input gradients where needed."""
    total = forward_flops(layers, rows) if weight_grad else 0
    input_grad_layers = layers if first_input_grad else layers[1:]
    return total + forward_flops(input_grad_layers, rows)


@dataclass(frozen=True)
class NetworkShapes:
    """Matmul shapes of the world model's networks (one Q head in ``q``)."""

    encoder: Layers
    dynamics: Layers
    reward: Layers
    pi: Layers
    q: Layers
    num_q: int

    @classmethod
    def from_sizes(cls, obs_dim: int, action_dim: int, size: ModelSize, num_bins: int = 101) -> NetworkShapes:
        """Shapes of :class:`~sb3_tdmpc_pc2.world_model.WorldModel` built with these sizes."""
        latent, hidden = size.latent_dim, [size.mlp_dim, size.mlp_dim]
        za = latent + action_dim
        return cls(
            encoder=mlp_layers(obs_dim, [size.enc_dim] * max(size.num_enc_layers - 1, 1), latent),
            dynamics=mlp_layers(za, hidden, latent),
            reward=mlp_layers(za, hidden, num_bins),
            pi=mlp_layers(latent, hidden, 2 * action_dim),
            q=mlp_layers(za, hidden, num_bins),
            num_q=size.num_q,
        )

    @classmethod
    def from_world_model(cls, world_model: WorldModel) -> NetworkShapes:
        return cls.from_sizes(world_model.obs_dim, world_model.action_dim, world_model.size, world_model.num_bins)

    @property
    def num_weights(self) -> int:
        """Matmul weight entries of the online networks (a check against the built model)."""
        nets = (self.encoder, self.dynamics, self.reward, self.pi)
        return sum(i * o for net in nets for i, o in net) + self.num_q * sum(i * o for i, o in self.q)


class Matmul(NamedTuple):
    """``count`` products ``(m, k) @ (k, n)``: ``2 m k n`` FLOPs each."""

    m: int
    k: int
    n: int
    count: int = 1  # type: ignore[assignment]  # a field named as callers use it, shadowing tuple.count

    @property
    def flops(self) -> int:
        return 2 * self.m * self.k * self.n * self.count


def forward_matmuls(layers: Layers, rows: int, count: int = 1) -> list[Matmul]:
    """The products of a forward pass of ``rows`` inputs, ``(rows, in) @ (in, out)`` per layer."""
    return [Matmul(rows, i, o, count) for i, o in layers]


def backward_matmuls(
    layers: Layers, rows: int, weight_grad: bool = True, first_input_grad: bool = True, count: int = 1
) -> list[Matmul]:
    """The products of a backward pass: ``(in, rows) @ (rows, out)`` per weight gradient and
    ``(rows, out) @ (out, in)`` per input gradient (see the module for which are needed)."""
    products = [Matmul(i, rows, o, count) for i, o in layers] if weight_grad else []
    input_grad_layers = layers if first_input_grad else layers[1:]
    return products + [Matmul(rows, o, i, count) for i, o in input_grad_layers]


def plan_matmuls(shapes: NetworkShapes, config: PlannerConfig, n_envs: int = 1) -> list[Matmul]:
    """Every product of one MPPI planning call, computed plainly (per sample, per network, per head)."""
    h, f = config.horizon, forward_matmuls
    n, p = n_envs * config.num_samples, n_envs * config.num_pi_trajs
    products = f(shapes.encoder, n_envs)
    products += f(shapes.pi, p, h) + f(shapes.dynamics, p, h - 1)
    per_iteration = f(shapes.dynamics, n, h) + f(shapes.reward, n, h) + f(shapes.pi, n) + f(shapes.q, n, 2)
    return products + [m._replace(count=m.count * config.iterations) for m in per_iteration]


def update_matmuls(shapes: NetworkShapes, batch_size: int = 256, horizon: int = 3) -> list[Matmul]:
    """Every product of one world-model + policy update, computed plainly (see the module for the terms)."""
    f, b, hb, k = forward_matmuls, backward_matmuls, horizon * batch_size, shapes.num_q
    products = f(shapes.encoder, hb) + f(shapes.pi, hb) + f(shapes.q, hb, 2)  # targets
    products += f(shapes.encoder, batch_size) + b(shapes.encoder, batch_size, first_input_grad=False)
    for net in (shapes.dynamics, shapes.reward):
        products += f(net, hb) + b(net, hb)
    products += f(shapes.q, hb, k) + b(shapes.q, hb, count=k)  # value loss, every head
    products += f(shapes.pi, hb) + b(shapes.pi, hb, first_input_grad=False)  # policy step
    products += f(shapes.q, hb, 2) + b(shapes.q, hb, weight_grad=False, count=2)  # frozen heads
    return products


def plan_flops(shapes: NetworkShapes, config: PlannerConfig, n_envs: int = 1) -> int:
    """Canonical matmul FLOPs of one MPPI planning call for ``n_envs`` environments (see the module)."""
    return sum(m.flops for m in plan_matmuls(shapes, config, n_envs))


def update_flops(shapes: NetworkShapes, batch_size: int = 256, horizon: int = 3) -> int:
    """Canonical matmul FLOPs of one world-model + policy update (see the module for the terms)."""
    return sum(m.flops for m in update_matmuls(shapes, batch_size, horizon))


__all__ = [
    "Matmul",
    "NetworkShapes",
    "backward_flops",
    "backward_matmuls",
    "forward_flops",
    "forward_matmuls",
    "mlp_layers",
    "plan_flops",
    "plan_matmuls",
    "update_flops",
    "update_matmuls",
]
