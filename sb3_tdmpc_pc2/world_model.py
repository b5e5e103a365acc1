"""The TD-MPC2 latent world model: encoder, latent dynamics, reward, policy prior and Q ensemble."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import NamedTuple, cast

import torch as th
import torch.nn.functional as F
from torch import nn

from sb3_tdmpc_pc2.layers import EnsembleMLP, NormedLinear, affine, init_weights, mlp
from sb3_tdmpc_pc2.math import bin_centers, gaussian_log_prob, squashed_log_std, tanh_log_det_jacobian, two_hot_inv

LOG_STD_MIN = -10.0
LOG_STD_MAX = 2.0
#: When the Q heads drop units: ``"train"`` only in the online heads' training mode (``nn.Dropout``'s rule),
#: ``"always"`` at every call of the online and target heads (the reference's and TD-MPC2's published code).
Q_DROPOUT_MODES = ("train", "always")


@dataclass(frozen=True)
class ModelSize:
    """Architecture sizes of one world-model preset."""

    enc_dim: int
    mlp_dim: int
    latent_dim: int
    num_enc_layers: int
    num_q: int


#: TD-MPC2's presets, keyed by approximate parameter count in millions.
MODEL_SIZES: dict[int, ModelSize] = {
    1: ModelSize(enc_dim=256, mlp_dim=384, latent_dim=128, num_enc_layers=2, num_q=2),
    5: ModelSize(enc_dim=256, mlp_dim=512, latent_dim=512, num_enc_layers=2, num_q=5),
    19: ModelSize(enc_dim=1024, mlp_dim=1024, latent_dim=768, num_enc_layers=3, num_q=5),
    48: ModelSize(enc_dim=1792, mlp_dim=1792, latent_dim=768, num_enc_layers=4, num_q=5),
    317: ModelSize(enc_dim=4096, mlp_dim=4096, latent_dim=1376, num_enc_layers=5, num_q=8),
}


def resolve_model_size(model_size: int, **overrides: int | None) -> ModelSize:
    """The preset ``model_size`` with any explicit (non-``None``) sizes in ``overrides`` applied."""
    if model_size not in MODEL_SIZES:
        raise ValueError(f"model_size must be one of {sorted(MODEL_SIZES)}, got {model_size!r}.")
    preset = MODEL_SIZES[model_size]
    values = {name: getattr(preset, name) for name in preset.__dataclass_fields__}
    for name, value in overrides.items():
        if name not in values:
            raise TypeError(f"Unknown architecture size {name!r}; valid names are {sorted(values)}.")
        if value is not None:
            if int(value) < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}.")
            values[name] = int(value)
    return ModelSize(**values)


class PolicyOutput(NamedTuple):
    """Output of the policy prior pi(z)."""

    mean_action: th.Tensor  #: tanh of the Gaussian mean, the nominal policy's deterministic action
    action: th.Tensor  #: reparameterised tanh-squashed sample
    log_prob: th.Tensor  #: log pi(action), reference convention, shape (..., 1)
    log_std: th.Tensor  #: log standard deviation of the pre-tanh Gaussian


class RolloutWeights(NamedTuple):
    """The first layers of dynamics and reward stacked into one affine map (they read the same input)."""

    weight: th.Tensor  #: (2 * mlp_dim, latent_dim + action_dim)
    bias: th.Tensor  #: (2 * mlp_dim,)
    latent_dim: int


class WorldModel(nn.Module):
    """Encoder ``h(s)``, dynamics ``d(z, a)``, reward ``R(z, a)``, policy ``pi(z)`` and Q ensemble.

    Latents are SimNorm-normalised. Reward and Q predict logits over ``num_bins`` two-hot bins in symlog
    space. The target Q ensemble is a Polyak-averaged copy that is never in training mode. ``q_dropout``
    (one of :data:`Q_DROPOUT_MODES`) says when the Q heads' first layer drops units.
    """

    bins: th.Tensor  #: the two-hot bin centres (a non-persistent buffer)

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        size: ModelSize,
        simnorm_dim: int = 8,
        num_bins: int = 101,
        vmin: float = -10.0,
        vmax: float = 10.0,
        dropout: float = 0.01,
        log_prob_convention: str = "reference",
        q_dropout: str = "train",
    ) -> None:
        super().__init__()
        if q_dropout not in Q_DROPOUT_MODES:
            raise ValueError(
                f"q_dropout must be 'train' (drop Q units only while updating, the default) or 'always' (at every "
                f"Q evaluation, as the reference code), got {q_dropout!r}."
            )
        if size.latent_dim % simnorm_dim != 0:
            raise ValueError(f"latent_dim ({size.latent_dim}) must be a multiple of simnorm_dim ({simnorm_dim}).")
        self.obs_dim, self.action_dim, self.size = obs_dim, action_dim, size
        self.num_bins, self.vmin, self.vmax = num_bins, vmin, vmax
        self.log_prob_convention, self.q_dropout = log_prob_convention, q_dropout
        latent, hidden = size.latent_dim, [size.mlp_dim, size.mlp_dim]
        self.encoder = mlp(obs_dim, [size.enc_dim] * max(size.num_enc_layers - 1, 1), latent, simnorm_dim=simnorm_dim)
        self.dynamics = mlp(latent + action_dim, hidden, latent, simnorm_dim=simnorm_dim)
        self.reward = mlp(latent + action_dim, hidden, num_bins)
        self.pi = mlp(latent, hidden, 2 * action_dim)
        self.q_ensemble = EnsembleMLP(
            size.num_q, latent + action_dim, hidden, num_bins, dropout=dropout, dropout_always=q_dropout == "always"
        )
        self.apply(init_weights)
        reward_out = cast(nn.Linear, self.reward[-1])  # mlp() ends in a plain Linear without simnorm_dim
        nn.init.zeros_(reward_out.weight)
        nn.init.zeros_(reward_out.bias)
        self.q_ensemble.zero_output_layer()
        self.target_q_ensemble = copy.deepcopy(self.q_ensemble).requires_grad_(False).train(False)
        self.register_buffer("bins", bin_centers(num_bins, vmin, vmax), persistent=False)

    def train(self, mode: bool = True) -> WorldModel:
        super().train(mode)
        self.target_q_ensemble.train(False)
        return self

    def encode(self, obs: th.Tensor) -> th.Tensor:
        return self.encoder(obs)

    def next(self, z: th.Tensor, action: th.Tensor) -> th.Tensor:
        return self.dynamics(th.cat([z, action], dim=-1))

    def reward_logits(self, z: th.Tensor, action: th.Tensor) -> th.Tensor:
        return self.reward(th.cat([z, action], dim=-1))

    def rollout_weights(self) -> RolloutWeights:
        """Stacked first layers of dynamics and reward, for :meth:`rollout_step` (build once per plan)."""
        first_dyn, first_rew = cast(NormedLinear, self.dynamics[0]), cast(NormedLinear, self.reward[0])
        return RolloutWeights(
            th.cat([first_dyn.weight, first_rew.weight]), th.cat([first_dyn.bias, first_rew.bias]), self.size.latent_dim
        )

    def project_latent(self, z: th.Tensor, weights: RolloutWeights) -> th.Tensor:
        """The latent half of the stacked first layers (plus bias), for a start state shared by many actions."""
        return affine(z, weights.weight[:, : weights.latent_dim], weights.bias)

    def rollout_step(
        self, z: th.Tensor, action: th.Tensor, weights: RolloutWeights, projected: th.Tensor | None = None
    ) -> tuple[th.Tensor, th.Tensor]:
        """``(d(z, a), R(z, a))`` with one matmul for both first layers.

        :param projected: :meth:`project_latent` of ``z`` broadcastable to the batch; when given, only
            the action half of the first layers is computed here.
        :return: next latent and scalar reward, equal to :meth:`next` and :meth:`reward_value`
        """
        if projected is None:
            hidden = affine(th.cat([z, action], dim=-1), weights.weight, weights.bias)
        else:
            hidden = projected + F.linear(action, weights.weight[:, weights.latent_dim :])
        hidden_dyn, hidden_rew = hidden.chunk(2, dim=-1)
        first_dyn, first_rew = cast(NormedLinear, self.dynamics[0]), cast(NormedLinear, self.reward[0])
        next_z = self.dynamics[1:](first_dyn.post(hidden_dyn))
        reward = two_hot_inv(self.reward[1:](first_rew.post(hidden_rew)), self.bins)
        return next_z, reward

    def policy(self, z: th.Tensor, eps: th.Tensor | None = None) -> PolicyOutput:
        """Sample from the squashed-Gaussian policy prior; ``eps`` fixes the noise (for tests)."""
        mu, raw_log_std = self.pi(z).chunk(2, dim=-1)
        log_std = squashed_log_std(raw_log_std, LOG_STD_MIN, LOG_STD_MAX)
        if eps is None:
            eps = th.randn_like(mu)
        action = th.tanh(mu + eps * log_std.exp())
        log_prob = gaussian_log_prob(eps, log_std, self.log_prob_convention) - tanh_log_det_jacobian(action)
        return PolicyOutput(th.tanh(mu), action, log_prob, log_std)

    def raw_log_likelihood(self, z: th.Tensor, action: th.Tensor) -> th.Tensor:
        """``log pi(a | z)`` as the reference's ``log_pi_action`` (used by AWAC-MPC), shape ``(..., 1)``.

        The Gaussian log-density (this model's convention) of ``action`` under pi's *raw* outputs: the
        mean before tanh and the log-std before its bounds, ``eps = (a - mu) / (exp(log_std) + 1e-8)``;
        no squash correction.
        """
        mu, raw_log_std = self.pi(z).chunk(2, dim=-1)
        eps = (action - mu) / (raw_log_std.exp() + 1e-8)
        return gaussian_log_prob(eps, raw_log_std, self.log_prob_convention)

    def random_q_heads(self, n: int = 2) -> th.Tensor:
        """``n`` distinct Q heads drawn uniformly, as a device tensor (no host synchronisation)."""
        perm = th.randperm(self.size.num_q, device=self.bins.device)
        # split, not perm[:n]: Inductor's randperm-index pattern fails on the slice (torch 2.13)
        return perm.split([n, perm.shape[0] - n])[0]

    def q_logits(
        self,
        z: th.Tensor,
        action: th.Tensor,
        heads: th.Tensor | None = None,
        target: bool = False,
        detach_params: bool = False,
    ) -> th.Tensor:
        """Logits of the selected Q heads (all when ``heads`` is None), shape ``(num_heads, ..., num_bins)``."""
        ensemble = self.target_q_ensemble if target else self.q_ensemble
        return ensemble(th.cat([z, action], dim=-1), heads, detach_params=detach_params)

    def q_value(
        self, z: th.Tensor, action: th.Tensor, reduce: str = "avg", target: bool = False, detach_params: bool = False
    ) -> th.Tensor:
        """Scalar Q of two randomly chosen heads, averaged (``"avg"``) or the minimum (``"min"``), ``(..., 1)``.

        Only the two chosen heads are evaluated.
        """
        values = two_hot_inv(self.q_logits(z, action, self.random_q_heads(2), target, detach_params), self.bins)
        if reduce == "avg":
            return values.mean(0)
        if reduce == "min":
            return values.min(0).values
        raise ValueError(f"reduce must be 'avg' or 'min', got {reduce!r}.")

    def reward_value(self, z: th.Tensor, action: th.Tensor) -> th.Tensor:
        return two_hot_inv(self.reward_logits(z, action), self.bins)

    @th.no_grad()
    def soft_update_target(self, tau: float) -> None:
        """Polyak update of the target Q ensemble: ``target <- lerp(target, online, tau)``."""
        th._foreach_lerp_(list(self.target_q_ensemble.parameters()), list(self.q_ensemble.parameters()), tau)

    def model_parameter_groups(self, learning_rate: float, enc_lr_scale: float) -> list[dict]:
        """Optimizer parameter groups of everything but the policy (encoder at a scaled learning rate)."""
        return [
            {"params": list(self.encoder.parameters()), "lr": learning_rate * enc_lr_scale, "lr_scale": enc_lr_scale},
            {
                "params": [*self.dynamics.parameters(), *self.reward.parameters(), *self.q_ensemble.parameters()],
                "lr": learning_rate,
                "lr_scale": 1.0,
            },
        ]
