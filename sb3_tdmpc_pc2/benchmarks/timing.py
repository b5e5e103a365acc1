"""Timing primitives of the benchmark: the wall-clock seconds of a call, on CPU and CUDA alike.

:func:`time_with_probe` times the calls of the large models with a matmul probe
(:class:`~sb3_tdmpc_pc2.benchmarks.probes.MatmulProbe`) after every timed run, and :class:`Timing` sets the
result against the compute limit; :func:`time_steady` times the millisecond calls of small models in a row,
with no probe between them; ``_time_once`` times a single (e.g. compiling) call. CUDA work is synchronised
(``_sync``) before every reading of the clock.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any, NamedTuple, Protocol

import torch as th


class Probe(Protocol):
    """What :func:`time_with_probe` needs of a probe (:class:`~sb3_tdmpc_pc2.benchmarks.probes.MatmulProbe`): its
    device, and a call that measures GFLOP/s. A protocol, so that this module imports nothing of ``probes``, which
    imports :func:`_sync` from here."""

    device: th.device

    def __call__(self) -> float: ...


def _sync(device: th.device) -> None:
    if device.type == "cuda":
        th.cuda.synchronize(device)


class Timing(NamedTuple):
    """Seconds of the timed runs of one figure and the probe throughput beside them."""

    median_s: float
    best_s: float
    probe_gflops: float  #: median of the probes after each run
    cpu_share: float  #: process CPU time / (wall time * threads): about 1 on an idle machine

    def ratio(self, flops: float, best: bool = False) -> float:
        """Measured time / compute limit, the limit being ``flops`` at the probed throughput."""
        return (self.best_s if best else self.median_s) * self.probe_gflops * 1e9 / flops


def time_with_probe(fn: Callable[[], Any], probe: Probe, repeats: int, warmup: int) -> Timing:
    """Time ``fn`` ``repeats`` times after ``warmup`` calls, probing matmul throughput after every timed run."""
    for _ in range(warmup):
        fn()
    times, cpu, gflops = [], [], []
    for _ in range(repeats):
        _sync(probe.device)
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        _sync(probe.device)
        times.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
        gflops.append(probe())
    share = sum(cpu) / (sum(times) * th.get_num_threads()) if probe.device.type == "cpu" else float("nan")
    return Timing(statistics.median(times), min(times), statistics.median(gflops), share)


def time_steady(fn: Callable[[], Any], device: th.device, repeats: int, warmup: int, calls: int = 50) -> float:
    """Median over ``repeats`` runs of the mean seconds per call of ``calls`` consecutive calls of ``fn``.

    For the millisecond calls of small models: consecutive, as collection makes them, with no probe in between
    (a probe's large AVX matmuls between single calls leave the caches cold and the core clocked down, which
    doubles a 3 ms call; :func:`time_with_probe` is for the ratios of the large models).
    """
    for _ in range(max(warmup, 1) * 5):
        fn()
    times = []
    for _ in range(repeats):
        _sync(device)
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        _sync(device)
        times.append((time.perf_counter() - start) / calls)
    return statistics.median(times)


def _time_once(fn: Callable[[], Any], device: th.device) -> float:
    _sync(device)
    start = time.perf_counter()
    fn()
    _sync(device)
    return time.perf_counter() - start
