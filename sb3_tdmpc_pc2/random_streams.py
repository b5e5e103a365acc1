"""Streams of torch random draws of their own, for code that draws from torch's global generators.

The plan and the update (MPPI noise, pi's samples, dropout masks, the Q heads) draw from torch's default
generators, as the reference code does. :class:`TorchStream` gives such a block a generator of its own: within
``with stream:`` the device's default generators hold the stream's state, and after it they hold what they held
before, so the block's draws neither consume nor depend on the global stream.

A model's training rollout plans and its updates draw from the model's training stream
(:func:`training_stream_seed`), or, for a seed of a pack, from the pack's (:class:`~sb3_tdmpc_pc2.lockstep.Lockstep`).
Either way the global streams are left to everything else a model draws (the paper protocol's evaluation noise, a
callback's draws), in the same order packed or alone.
"""

from __future__ import annotations

import zlib
from types import TracebackType

import numpy as np
import torch as th


def default_generators(device: th.device | str) -> list[th.Generator]:
    """The generators that torch's random functions draw from for tensors on ``device``: the CPU's, and the
    device's own for a CUDA device."""
    device = th.device(device)
    generators = [th.random.default_generator]
    if device.type == "cuda":
        th.cuda.init()
        index = device.index if device.index is not None else th.cuda.current_device()
        generators.append(th.cuda.default_generators[index])
    return generators


def training_stream_seed(seed: int | None, purpose: str = "training") -> int:
    """The seed of the stream a model of random seed ``seed`` plans and updates with: derived from ``seed`` (a
    stream apart from the global one that ``seed`` seeds, from which the networks were initialised), or drawn
    from the OS's entropy where ``seed`` is ``None``."""
    if seed is None:
        return th.Generator().seed()
    entropy = [seed % 2**64, zlib.crc32(purpose.encode())]
    return int(np.random.SeedSequence(entropy).generate_state(1, np.uint64)[0])


class TorchStream:
    """A torch random stream of its own: ``with stream:`` runs a block on it (see the module docstring).

    Blocks may nest (an inner ``with`` of the same stream is part of the outer block's draws).

    :param seed: seed of the stream's generators
    :param device: the device whose generators the block's draws come from (the CPU's always; a CUDA device's too)
    """

    def __init__(self, seed: int, device: th.device | str = "cpu") -> None:
        self.device = th.device(device)
        self._states = [
            th.Generator(device=generator.device).manual_seed(seed).get_state()
            for generator in default_generators(self.device)
        ]
        self._saved: list[th.Tensor] = []
        self._depth = 0

    def __enter__(self) -> TorchStream:
        self._depth += 1
        if self._depth == 1:
            generators = default_generators(self.device)
            self._saved = [generator.get_state() for generator in generators]
            for generator, state in zip(generators, self._states, strict=True):
                generator.set_state(state)
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self._depth -= 1
        if self._depth == 0:
            generators = default_generators(self.device)
            self._states = [generator.get_state() for generator in generators]
            for generator, state in zip(generators, self._saved, strict=True):
                generator.set_state(state)
            self._saved = []
