"""Matmul probes: the machine's dense fp32 matmul throughput, and the time of a plan's or an update's own products.

:class:`MatmulProbe` runs products of the shapes :data:`PROBE_SHAPES` and gives GFLOP/s, the denominator of
every compute limit; it runs between the timed runs of a figure, so that load from other processes slows both
alike. :class:`LayerShapeProbe` runs the canonical products of :mod:`sb3_tdmpc_pc2.benchmarks.flops` on their
own (smaller) shapes: the tighter limit of the same FLOPs.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Sequence

import torch as th

from sb3_tdmpc_pc2.benchmarks.flops import Matmul
from sb3_tdmpc_pc2.benchmarks.timing import _sync

#: (rows, in, out) of the matmuls that probe throughput: the planner's and the update's typical shapes
PROBE_SHAPES = ((512, 512, 512), (768, 573, 512), (4096, 512, 512))


class MatmulProbe:
    """Dense fp32 matmul throughput on ``device`` in GFLOP/s: ``passes`` passes over :data:`PROBE_SHAPES`.

    ``measure`` raises ``passes`` until one probe lasts at least ``min_seconds`` (fast devices).
    """

    def __init__(self, device: th.device, min_seconds: float = 0.02) -> None:
        self.device, self.min_seconds, self.passes = device, min_seconds, 1
        gen = th.Generator(device="cpu").manual_seed(0)
        self.operands = [
            (th.randn(m, k, generator=gen).to(device), th.randn(k, n, generator=gen).to(device))
            for m, k, n in PROBE_SHAPES
        ]
        self.flops = sum(2 * m * k * n for m, k, n in PROBE_SHAPES)
        self.samples: list[float] = []  # every probe of the run, GFLOP/s

    def __call__(self, record: bool = True) -> float:
        _sync(self.device)
        start = time.perf_counter()
        for _ in range(self.passes):
            for a, b in self.operands:
                a @ b
        _sync(self.device)
        gflops = self.passes * self.flops / (time.perf_counter() - start) / 1e9
        if record:
            self.samples.append(gflops)
        return gflops

    def measure(self, repeats: int, warmup: int = 2) -> float:
        """Calibrate ``passes``, then the median of ``repeats`` probes."""
        for _ in range(warmup):
            self(record=False)
        while self.passes * self.flops / (self(record=False) * 1e9) < self.min_seconds and self.passes < 2**16:
            self.passes *= 2
        return statistics.median(self() for _ in range(repeats))


class LayerShapeProbe:
    """The time of the canonical products themselves: each :class:`~sb3_tdmpc_pc2.benchmarks.flops.Matmul` of a
    plan or an update run alone, on random operands of its own shape, ``count`` times.

    The square probe overstates what the small layers can reach (a (512, 133) @ (133, 384) product runs
    well below the peak); this is the tighter limit of the same FLOPs on the layers' own shapes.
    """

    def __init__(self, device: th.device, products: Sequence[Matmul]) -> None:
        self.device = device
        gen = th.Generator(device="cpu").manual_seed(0)
        merged: dict[tuple[int, int, int], int] = {}
        for mm in products:
            merged[(mm.m, mm.k, mm.n)] = merged.get((mm.m, mm.k, mm.n), 0) + mm.count
        self.products = [
            (th.randn(m, k, generator=gen).to(device), th.randn(k, n, generator=gen).to(device), count)
            for (m, k, n), count in merged.items()
        ]

    def __call__(self) -> float:
        """Seconds of one pass over every product."""
        _sync(self.device)
        start = time.perf_counter()
        for a, b, count in self.products:
            for _ in range(count):
                a @ b
        _sync(self.device)
        return time.perf_counter() - start

    def measure(self, repeats: int, warmup: int = 1) -> float:
        for _ in range(warmup):
            self()
        return statistics.median(self() for _ in range(repeats))
