"""One stream of π's noise and the Q heads' dropout masks for the reference agent and ours (the update lockstep).

:class:`SharedNoise` gives every agent the same k-th draw of a given size within an update;
:func:`share_reference_noise` and :func:`share_our_noise` make the two codes draw from it, and :func:`drawing_from`
routes ``th.randn_like`` (π's noise in both codes) and our ``layers.dropout`` through it for a block.
Used by :mod:`sb3_tdmpc_pc2.experiments.update_lockstep`.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import torch as th
from torch import nn


class SharedNoise:
    """One stream of π noise and dropout masks for several agents that make the same draws in the same order.

    ``begin(update)`` starts an update's draws; the k-th draw of a given size within it is the same tensor for
    every agent (a generator seeded by ``(seed, update, kind, size, k)``). ``probe()`` makes draws fixed across
    updates and turns dropout off, for reading the agents off at the same probe states.
    """

    def __init__(self, seed: int = 0, dropout: float = 0.01) -> None:
        self.seed, self.dropout = seed, dropout
        self.update = 0
        self.counts: dict[tuple[str, int], int] = {}
        self.probing = False

    def begin(self, update: int) -> None:
        self.update, self.counts = update, {}

    @contextmanager
    def probe(self) -> Iterator[None]:
        saved = self.update, self.counts, self.probing
        self.update, self.counts, self.probing = -1, {}, True
        try:
            yield
        finally:
            self.update, self.counts, self.probing = saved

    def _generator(self, kind: str, numel: int) -> th.Generator:
        k = self.counts.get((kind, numel), 0)
        self.counts[(kind, numel)] = k + 1
        key = f"{self.seed}/{self.update}/{kind}/{numel}/{k}".encode()
        return th.Generator().manual_seed(zlib.crc32(key) * 1_000_003 + self.update)

    def randn_like(self, x: th.Tensor, **_: Any) -> th.Tensor:
        noise = th.randn(x.shape, generator=self._generator("randn", x.numel()), dtype=x.dtype)
        return noise.to(x.device)

    def keep_multiplier(self, numel: int, dtype: th.dtype) -> th.Tensor:
        """``(numel,)`` of ``1 / (1 - p)``, each entry 0 with probability ``p``; ones while probing."""
        if self.probing:
            return th.ones(numel, dtype=dtype)
        uniform = th.rand(numel, generator=self._generator("dropout", numel), dtype=th.float64)
        return (uniform >= self.dropout).to(dtype) / (1.0 - self.dropout)


class _DropoutFromNoise(nn.Module):
    """Stands in for the reference Q ensemble's ``nn.Dropout``: one head's slice of a mask for all heads."""

    def __init__(self, noise: SharedNoise, mode: str) -> None:
        super().__init__()
        self.noise, self.mode = noise, mode
        self.head, self.heads, self.online_training = 0, 1, True
        self.mask: th.Tensor | None = None

    def forward(self, x: th.Tensor) -> th.Tensor:
        if self.mode == "train" and not self.online_training:
            return x
        if self.head == 0:
            self.mask = self.noise.keep_multiplier(self.heads * x.numel(), x.dtype)
        assert self.mask is not None
        return x * self.mask.view(self.heads, *x.shape)[self.head]


def share_reference_noise(agent: Any, noise: SharedNoise, mode: str) -> None:
    """Make the reference agent draw π's noise and Q's dropout masks from ``noise``.

    Its Q ensembles (a vmap over a copy of the first head) are evaluated head by head instead, the same
    arithmetic, so that each head takes its slice of one mask drawn for all heads in our layout.
    """
    model = agent.model
    function = model._Qs.vmap.__wrapped__  # combine_state_for_ensemble's functional copy of the first head
    dropout = _DropoutFromNoise(noise, mode)
    replaced = 0
    for module in function.stateless_model.modules():
        if isinstance(getattr(module, "dropout", None), nn.Dropout):
            module.dropout = dropout
            replaced += 1
    if replaced != 1:
        raise ValueError(f"expected one dropout in the reference's Q head, found {replaced}")

    def looped(ensemble: Any, online: bool) -> Callable[..., th.Tensor]:
        def forward(*args: Any) -> th.Tensor:
            heads = len(ensemble.params[0])
            dropout.heads, outputs = heads, []
            dropout.online_training = online and ensemble.training
            for head in range(heads):
                dropout.head = head
                outputs.append(function([p[head] for p in ensemble.params], (), *args))
            return th.stack(outputs)

        return forward

    model._Qs.forward = looped(model._Qs, online=True)
    model._target_Qs.forward = looped(model._target_Qs, online=False)


def share_our_noise(model: Any) -> None:
    """Make our model take both Q heads in the reference's order; π's noise and the dropout masks come from the
    stream inside :func:`drawing_from` (our model's ``q_dropout`` says when its heads drop, as the reference's)."""
    model.policy.world_model.random_q_heads = lambda n=2: th.arange(n)  # both heads of num_q = 2


@contextmanager
def drawing_from(noise: SharedNoise) -> Iterator[None]:
    """Route ``th.randn_like`` (π's noise in both codes) and our ``layers.dropout`` through ``noise``."""
    from sb3_tdmpc_pc2 import layers

    saved_randn_like, saved_dropout = th.randn_like, layers.dropout

    def dropout(x: th.Tensor, p: float, training: bool = True) -> th.Tensor:
        if not training or p == 0.0:
            return x
        return x * noise.keep_multiplier(x.numel(), x.dtype).view(x.shape)

    th.randn_like, layers.dropout = noise.randn_like, dropout  # type: ignore[assignment]
    try:
        yield
    finally:
        th.randn_like, layers.dropout = saved_randn_like, saved_dropout
