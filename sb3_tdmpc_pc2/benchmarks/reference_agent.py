"""The public reference agent (TD-M(PC)^2's ``tdmpc_square``) timed beside this project, for the benchmark.

The reference code is never part of this project: ``python -m sb3_tdmpc_pc2.benchmarks.benchmark --reference-path DIR``
loads it from a folder you provide (a checkout of ``DarthUtopian/tdmpc_square_public``, or any folder
holding its ``tdmpc_square`` package), builds its agent at the same configuration as ours, and times its
``act`` (encode + MPPI plan) and ``update`` (one world-model and one policy step, the target update) on
synthetic inputs of the same shapes. Its own replay buffer (torchrl) is not needed: a stand-in returns
fixed batches, so the figure is the update alone, as ours is.
"""

from __future__ import annotations

import importlib
import math
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import torch as th

#: the package and module of the reference agent inside a checkout
REFERENCE_PACKAGE = "tdmpc_square"


def find_reference_package(path: Path) -> Path:
    """The folder to put on ``sys.path`` so that ``import tdmpc_square`` finds the reference agent.

    :raises ValueError: when neither ``path`` nor ``path/tdmpc_square`` holds the package
    """
    for root in (path, path / REFERENCE_PACKAGE):
        if (root / REFERENCE_PACKAGE / f"{REFERENCE_PACKAGE}.py").is_file():
            return root
    raise ValueError(
        f"--reference-path {path}: no {REFERENCE_PACKAGE}/{REFERENCE_PACKAGE}.py there "
        f"or in {path / REFERENCE_PACKAGE}. "
        "Give a checkout of DarthUtopian/tdmpc_square_public (or the folder holding its tdmpc_square package)."
    )


def reference_config(obs_dim: int, action_dim: int, settings: dict[str, Any]) -> SimpleNamespace:
    """The reference's ``cfg`` for a single-task state-based agent at ``settings`` (our keyword names:
    ``latent_dim, mlp_dim, enc_dim, num_enc_layers, num_q, batch_size, horizon, iterations, num_samples,
    num_elites, num_pi_trajs``).

    The reference adds two MPPI iterations for action_dim >= 20 on its own; the value given here is
    lowered by them, so both agents plan with ``settings["iterations"]``.
    """
    num_bins, vmin, vmax = 101, -10.0, 10.0
    iterations = settings["iterations"] - 2 * int(action_dim >= 20)
    return SimpleNamespace(
        task="benchmark",
        tasks=["benchmark"],
        multitask=False,
        obs="state",
        obs_shape={"state": (obs_dim,)},
        action_dim=action_dim,
        action_dims=[action_dim],
        episode_length=1000,
        episode_lengths=[1000],
        task_dim=0,
        mpc=True,
        latent_dim=settings["latent_dim"],
        mlp_dim=settings["mlp_dim"],
        enc_dim=settings["enc_dim"],
        num_enc_layers=settings["num_enc_layers"],
        num_q=settings["num_q"],
        simnorm_dim=8,
        num_channels=32,
        dropout=0.01,
        num_bins=num_bins,
        vmin=vmin,
        vmax=vmax,
        bin_size=(vmax - vmin) / (num_bins - 1),
        log_std_min=-10,
        log_std_max=2,
        batch_size=settings["batch_size"],
        horizon=settings["horizon"],
        iterations=iterations,
        num_samples=settings["num_samples"],
        num_elites=settings["num_elites"],
        num_pi_trajs=settings["num_pi_trajs"],
        min_std=0.05,
        max_std=2.0,
        temperature=0.5,
        lr=3e-4,
        enc_lr_scale=0.3,
        grad_clip_norm=20.0,
        tau=0.01,
        rho=0.5,
        consistency_coef=20.0,
        reward_coef=0.1,
        value_coef=0.1,
        discount_denom=5,
        discount_min=0.95,
        discount_max=0.995,
        actor_mode="residual",
        prior_coef=1.0,
        scale_threshold=2.0,
        entropy_coef=1e-4,
        awac_lambda=1 / 3,
        exp_adv_min=0.1,
        exp_adv_max=10.0,
    )


class _FixedBatches:
    """Stands in for the reference's replay buffer: ``sample()`` returns the same time-major batch."""

    def __init__(self, cfg: SimpleNamespace, obs_dim: int, action_dim: int, seed: int = 0) -> None:
        gen = th.Generator().manual_seed(seed)
        horizon, batch = cfg.horizon, cfg.batch_size
        action = th.rand(horizon, batch, action_dim, generator=gen) * 2 - 1
        self.batch = (
            th.randn(horizon + 1, batch, obs_dim, generator=gen),
            action,
            (action + 0.1).clamp(-1, 1),  # the planner's mean
            th.full((horizon, batch, action_dim), 0.5),  # the planner's std
            th.randn(horizon, batch, 1, generator=gen),
            None,
        )

    def sample(self) -> tuple[Any, ...]:
        return self.batch


class ReferenceAgent:
    """The reference agent at a configuration, with ``plan()`` and ``update()`` to time.

    Importing the reference needs ``functorch.combine_state_for_ensemble``, which torch still ships.
    """

    def __init__(self, path: Path, obs_dim: int, action_dim: int, settings: dict[str, Any], seed: int = 0) -> None:
        root = str(find_reference_package(Path(path)))
        if root not in sys.path:
            sys.path.insert(0, root)
        module = importlib.import_module(f"{REFERENCE_PACKAGE}.{REFERENCE_PACKAGE}")
        th.manual_seed(seed)
        self.cfg = reference_config(obs_dim, action_dim, settings)
        self.agent = module.TDMPC2(self.cfg)
        self.buffer = _FixedBatches(self.cfg, obs_dim, action_dim, seed)
        self.obs = th.randn(obs_dim, generator=th.Generator().manual_seed(seed + 1))
        self.agent.act(self.obs, t0=True)  # sets the warm start the later plans shift

    def plan(self) -> None:
        """One training-time decision: encode, MPPI, sample (``act(obs, t0=False)``)."""
        self.agent.act(self.obs, t0=False)

    def update(self) -> None:
        """One update as the reference's trainer calls it (``agent.update(buffer)``)."""
        stats = self.agent.update(self.buffer)
        if not math.isfinite(stats["total_loss"]):
            raise RuntimeError("the reference agent's update diverged on synthetic data")
