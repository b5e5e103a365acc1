"""Measurements in a fresh process: compile time with a cold or a warm Inductor cache, and the peak RSS of ``learn``.

:func:`compile_seconds` and :func:`learn_peak_rss_mb` run ``python -m sb3_tdmpc_pc2.benchmarks.benchmark`` with
its hidden ``--compile-time-child`` or ``--memory-child`` option, for which
:func:`~sb3_tdmpc_pc2.benchmarks.benchmark.main` runs ``_compile_time_child`` or ``_memory_child`` here and prints
their figures as the last line, in JSON: only a fresh process has a first compile and a peak RSS that are the
measurement's own.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import torch as th

from sb3_tdmpc_pc2.benchmarks.benches import CPU_SMALL, cpu_small_keywords
from sb3_tdmpc_pc2.benchmarks.machine import peak_rss_mb
from sb3_tdmpc_pc2.benchmarks.synthetic import _build, _dims, _fill
from sb3_tdmpc_pc2.benchmarks.timing import _time_once


def compile_seconds(
    model_size: int | str, obs_dim: int, action_dim: int, cache_dir: str, threads: int
) -> dict[str, float]:
    """Seconds of the first (compiling) plan and update of a fresh process whose Inductor caches live
    in ``cache_dir``: a cold cache when the folder is new, a warm one when a process filled it before."""
    env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": cache_dir}
    command = [
        sys.executable,
        "-m",
        "sb3_tdmpc_pc2.benchmarks.benchmark",
        "--compile-time-child",
        f"{model_size}:{obs_dim}x{action_dim}",
        "--threads",
        str(threads),
    ]
    result = subprocess.run(command, env=env, capture_output=True, text=True, check=True)
    return json.loads(result.stdout.strip().splitlines()[-1])


def _compile_time_child(spec: str) -> dict[str, float]:
    size, dims = spec.split(":")
    obs_dim, action_dim = _dims(dims)
    device = th.device("cpu")
    if size == CPU_SMALL:
        model = _build(obs_dim, action_dim, None, device, None, compile=True, **cpu_small_keywords())
    else:
        model = _build(obs_dim, action_dim, int(size), device, 256, compile=True)
    obs, warm = th.randn(1, obs_dim), th.zeros(1, model.horizon, action_dim)
    plan_s = _time_once(lambda: model.policy.act(obs, warm, deterministic=False), device)
    _fill(model.replay_buffer, 600)
    model.policy.set_training_mode(True)
    update_s = _time_once(lambda: model._update(model.batch_size), device)
    return {"plan_s": plan_s, "update_s": update_s}


def learn_peak_rss_mb(
    model_size: int, obs_dim: int, action_dim: int, buffer_steps: int, threads: int
) -> dict[str, float]:
    """Peak RSS of a fresh process that runs ``learn`` (planning and updates) with a full replay buffer
    of ``buffer_steps`` synthetic transitions."""
    command = [
        sys.executable,
        "-m",
        "sb3_tdmpc_pc2.benchmarks.benchmark",
        "--memory-child",
        f"{model_size}:{obs_dim}x{action_dim}:{buffer_steps}",
        "--threads",
        str(threads),
    ]
    result = subprocess.run(command, capture_output=True, text=True, check=True)
    return json.loads(result.stdout.strip().splitlines()[-1])


def _memory_child(spec: str) -> dict[str, float]:
    size, dims, steps = spec.split(":")
    obs_dim, action_dim = _dims(dims)
    model = _build(obs_dim, action_dim, int(size), th.device("cpu"), 256, buffer_size=int(steps))
    buffer, rng = model.replay_buffer, np.random.default_rng(0)
    for start in range(0, buffer.buffer_size, 65536):  # every page written, in chunks
        rows = slice(start, min(start + 65536, buffer.buffer_size))
        n = rows.stop - rows.start
        buffer.observations[rows] = rng.standard_normal((n, 1, obs_dim), dtype=np.float32)
        for array in (buffer.actions, buffer.plan_mean):
            array[rows] = rng.uniform(-1, 1, (n, 1, action_dim)).astype(np.float32)
        buffer.plan_std[rows] = 0.5
        buffer.rewards[rows] = rng.standard_normal((n, 1), dtype=np.float32)
    buffer.dones[999::1000] = True
    buffer.timeouts[999::1000] = True
    for row in range(999, buffer.buffer_size, 1000):
        buffer.final_observations[(row, 0)] = buffer.observations[row, 0]
    buffer.full, buffer.pos = True, 0
    model.learning_starts, model.pretrain_steps = 0, 2
    model.learn(10)
    return {
        "peak_rss_mb": peak_rss_mb(),
        "buffer_gb": buffer.nbytes / 1e9,
        "buffer_bytes_per_step": buffer.nbytes / buffer.buffer_size,
    }
