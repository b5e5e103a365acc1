"""Speed and memory benchmark of TD-M(PC)^2: ``python -m sb3_tdmpc_pc2.benchmarks.benchmark``.

For each model size and (obs_dim, action_dim) it times MPPI planning (``TDMPCPolicy.act``, per call
and per action, for each ``n_envs``) and one update (``TDMPCPC2._update``: world-model step, policy
step, target update) and sets each against its *compute limit*: the canonical matmul FLOPs of
:mod:`sb3_tdmpc_pc2.benchmarks.flops` divided by the machine's dense fp32 matmul throughput. The throughput is
probed between the timed runs of every measurement (the same threads and device), so load from
other processes slows both alike and partly cancels in the ratio ``measured / limit``. It also
reports ``learn`` env steps/s on ``cartpole-swingup`` (5 obs, 1 action) after the seed phase, peak
RSS, and replay-buffer bytes per stored step. Figures are medians after warm-up.

The last line of output is one JSON object with every figure; ``--markdown BENCHMARKS.md``
rewrites the section between ``<!-- benchmark:start -->`` and ``<!-- benchmark:end -->``.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import pathlib
import platform
import resource
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any, NamedTuple, cast

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback

from sb3_tdmpc_pc2.algorithm import TDMPCPC2
from sb3_tdmpc_pc2.allocator import keep_freed_memory
from sb3_tdmpc_pc2.benchmarks.flops import Matmul, NetworkShapes, plan_flops, plan_matmuls, update_flops, update_matmuls
from sb3_tdmpc_pc2.buffer import PlannerReplayBuffer
from sb3_tdmpc_pc2.policy import TDMPCPolicy

MARK_START, MARK_END = "<!-- benchmark:start -->", "<!-- benchmark:end -->"
SECTION_TITLE = "## Planner and update (python -m sb3_tdmpc_pc2.benchmarks.benchmark)"
#: (rows, in, out) of the matmuls that probe throughput: the planner's and the update's typical shapes
PROBE_SHAPES = ((512, 512, 512), (768, 573, 512), (4096, 512, 512))
LEARN_ENV = "cartpole-swingup"
#: the paper's memory figure for a 1M-step h1hand buffer
BUFFER_LIMIT_BYTES = 1.4e9
#: name of the CPU configuration of ``zoo_configs/cpu_small`` in ``--compile-time`` specs and results
CPU_SMALL = "cpu_small"
#: the envs whose ``learn`` steps/s the cpu_small rows report, by their (obs, action) dims
CPU_SMALL_LEARN_ENVS = {(5, 1): "cartpole-swingup", (151, 61): "h1hand-walk"}


class SyntheticEnv(gym.Env):
    """Random observations of ``obs_dim`` and actions of ``action_dim``, episodes of ``episode_length`` steps."""

    def __init__(self, obs_dim: int, action_dim: int, episode_length: int = 1000) -> None:
        self.observation_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (action_dim,), np.float32)
        self.episode_length = episode_length
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._t = 0
        return self.observation_space.sample(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self._t += 1
        return self.observation_space.sample(), 0.0, False, self._t >= self.episode_length, {}


def _sync(device: th.device) -> None:
    if device.type == "cuda":
        th.cuda.synchronize(device)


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


class Timing(NamedTuple):
    """Seconds of the timed runs of one figure and the probe throughput beside them."""

    median_s: float
    best_s: float
    probe_gflops: float  #: median of the probes after each run
    cpu_share: float  #: process CPU time / (wall time * threads): about 1 on an idle machine

    def ratio(self, flops: float, best: bool = False) -> float:
        """Measured time / compute limit, the limit being ``flops`` at the probed throughput."""
        return (self.best_s if best else self.median_s) * self.probe_gflops * 1e9 / flops


def time_with_probe(fn: Callable[[], Any], probe: MatmulProbe, repeats: int, warmup: int) -> Timing:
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


def _build(
    obs_dim: int,
    action_dim: int,
    model_size: int | None,
    device: th.device,
    batch_size: int | None,
    compile: bool = False,
    buffer_size: int = 4096,
    **kwargs: Any,
) -> TDMPCPC2:
    """A model on :class:`SyntheticEnv`; ``model_size``/``batch_size`` ``None``: left to ``kwargs`` (a preset)."""
    env = SyntheticEnv(obs_dim, action_dim)
    policy_kwargs = {**kwargs.pop("policy_kwargs", {}), "compile": compile}
    sizes = {"model_size": model_size, "batch_size": batch_size}
    kwargs.update({key: value for key, value in sizes.items() if value is not None})
    return TDMPCPC2(
        env,
        buffer_size=buffer_size,
        learning_starts=0,
        discount=0.99,
        device=device,
        seed=0,
        policy_kwargs=policy_kwargs,
        **kwargs,
    )


def _fill(buffer: PlannerReplayBuffer, steps: int, seed: int = 0) -> None:
    """Store ``steps`` random transitions (one env, episodes of 1000 steps) with planner Gaussians."""
    rng = np.random.default_rng(seed)
    obs_dim, action_dim = buffer.obs_shape[0], buffer.action_dim
    obs = rng.standard_normal((1, obs_dim), dtype=np.float32)
    for t in range(steps):
        next_obs = rng.standard_normal((1, obs_dim), dtype=np.float32)
        action = rng.uniform(-1, 1, (1, action_dim)).astype(np.float32)
        done = np.array([(t + 1) % 1000 == 0])
        infos = [{"TimeLimit.truncated": bool(done[0])}]
        buffer.add(
            obs,
            next_obs,
            action,
            rng.standard_normal(1).astype(np.float32),
            done,
            infos,
            plan_mean=np.clip(action + 0.1, -1, 1),
            plan_std=np.full_like(action, 0.5),
        )
        obs = next_obs


def _figures(name: str, timing: Timing, flops: int) -> dict[str, float]:
    return {
        f"{name}_ms": 1e3 * timing.median_s,
        f"{name}_ms_best": 1e3 * timing.best_s,
        f"{name}_gflop": flops / 1e9,
        f"{name}_limit_ms": 1e3 * flops / (timing.probe_gflops * 1e9),
        f"{name}_ratio": timing.ratio(flops),
        f"{name}_ratio_best": timing.ratio(flops, best=True),
        f"{name}_probe_gflops": timing.probe_gflops,
        f"{name}_cpu_share": timing.cpu_share,
    }


def _planning_call(policy: TDMPCPolicy, obs: th.Tensor, warm: th.Tensor, deterministic: bool) -> Callable[[], None]:
    """A call that plans for ``obs`` from the warm start the previous call left, as collection does."""
    state = {"warm": warm}

    def act() -> None:
        state["warm"] = policy.act(obs, state["warm"], deterministic=deterministic).warm_start

    return act


def bench_config(
    model_size: int | None,
    obs_dim: int,
    action_dim: int,
    n_envs_list: Sequence[int],
    device: th.device,
    probe: MatmulProbe,
    repeats: int,
    warmup: int,
    batch_size: int | None,
    compile: bool = False,
    **kwargs: Any,
) -> dict[str, float]:
    """Plan and update latency of one (size, dims) configuration, with FLOPs and both ratios.

    With ``compile`` the first call of each figure (which compiles) is timed on its own
    (``*_first_call_s``) and left out of the figure.
    """
    if compile:
        _reset_compiler()
    model = _build(obs_dim, action_dim, model_size, device, batch_size, compile=compile, **kwargs)
    policy, config = model.policy, model.planner_config
    shapes = NetworkShapes.from_world_model(policy.world_model)
    out: dict[str, float] = {"iterations": config.iterations, "num_q": shapes.num_q, "compiled": float(compile)}
    policy.set_training_mode(False)
    for n_envs in n_envs_list:
        obs = th.randn(n_envs, obs_dim, device=device)
        act = _planning_call(policy, obs, th.zeros(n_envs, config.horizon, action_dim, device=device), True)
        out[f"plan_first_call_s_n{n_envs}"] = _time_once(act, device)
        timing = time_with_probe(act, probe, repeats, warmup)
        flops = plan_flops(shapes, config, n_envs)
        out.update({f"{name}_n{n_envs}": value for name, value in _figures("plan", timing, flops).items()})
        out[f"plan_ms_per_action_n{n_envs}"] = 1e3 * timing.median_s / n_envs
        layer_limit = LayerShapeProbe(device, plan_matmuls(shapes, config, n_envs)).measure(max(3, repeats // 2))
        out[f"plan_layer_limit_ms_n{n_envs}"] = 1e3 * layer_limit
        out[f"plan_layer_ratio_n{n_envs}"] = timing.median_s / layer_limit
    batch_size = model.batch_size
    _fill(model.replay_buffer, max(2 * batch_size, 600))
    policy.set_training_mode(True)
    out["update_first_call_s"] = _time_once(lambda: model._update(batch_size), device)
    timing = time_with_probe(lambda: model._update(batch_size), probe, repeats, warmup)
    out.update(_figures("update", timing, update_flops(shapes, batch_size, config.horizon)))
    layer_limit = LayerShapeProbe(device, update_matmuls(shapes, batch_size, config.horizon)).measure(
        max(3, repeats // 2)
    )
    out["update_layer_limit_ms"] = 1e3 * layer_limit
    out["update_layer_ratio"] = timing.median_s / layer_limit
    out["plan_gflop"] = out.get("plan_gflop_n1", float("nan"))
    return out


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


def cpu_small_keywords() -> dict[str, Any]:
    """The ``TDMPCPC2`` keywords of ``zoo_configs/cpu_small`` (the ``cpu-demo`` preset's architecture and MPPI
    population, horizon 3, batch 64) that matter for speed."""
    return {"preset": "cpu-demo"}


def cpu_small_settings(model: TDMPCPC2) -> dict[str, Any]:
    """The sizes of ``model`` in the reference agent's terms
    (:func:`~sb3_tdmpc_pc2.benchmarks.reference_agent.reference_config`)."""
    size, config = model.policy.size, model.planner_config
    return dict(
        latent_dim=size.latent_dim,
        mlp_dim=size.mlp_dim,
        enc_dim=size.enc_dim,
        num_enc_layers=size.num_enc_layers,
        num_q=size.num_q,
        batch_size=model.batch_size,
        horizon=config.horizon,
        iterations=config.iterations,
        num_samples=config.num_samples,
        num_elites=config.num_elites,
        num_pi_trajs=config.num_pi_trajs,
    )


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block with ``n`` torch threads, then restore the count."""
    before = th.get_num_threads()
    th.set_num_threads(n)
    try:
        yield
    finally:
        th.set_num_threads(before)


def bench_cpu_small(
    dims: tuple[int, int],
    device: th.device,
    repeats: int,
    warmup: int,
    learn_steps: int,
    reference_path: str | None = None,
    modes: Sequence[bool] = (False, True),
) -> dict[str, float]:
    """The cpu_small configuration at one thread: our plan and update (eager and compiled) and, with
    ``reference_path``, the reference agent's plan and update at the same configuration, timed in the same
    way in the same process; ``learn`` steps/s on the env of :data:`CPU_SMALL_LEARN_ENVS` for these dims.

    The plan is a training-time decision (``deterministic=False``) for one env, as collection makes it. Both
    agents are timed alike, :func:`time_steady` (calls in a row), as a training loop makes them.
    ``modes``: eager (``False``) and/or compiled (``True``).
    """
    obs_dim, action_dim = dims
    out: dict[str, float] = {}
    with torch_threads(1):
        for compiled in modes:
            suffix = "_compiled" if compiled else "_eager"
            if compiled:
                _reset_compiler()
            model = _build(obs_dim, action_dim, None, device, None, compile=compiled, **cpu_small_keywords())
            policy = model.policy
            obs = th.randn(1, obs_dim, device=device)
            act = _planning_call(policy, obs, th.zeros(1, model.horizon, action_dim, device=device), False)
            policy.set_training_mode(False)
            act()
            out[f"plan_ms{suffix}"] = 1e3 * time_steady(act, device, repeats, warmup)
            _fill(model.replay_buffer, 600)
            policy.set_training_mode(True)
            model._update(model.batch_size)
            update = functools.partial(model._update, model.batch_size)
            out[f"update_ms{suffix}"] = 1e3 * time_steady(update, device, repeats, warmup)
            settings = cpu_small_settings(model)
        if reference_path is not None:
            from sb3_tdmpc_pc2.benchmarks.reference_agent import ReferenceAgent

            reference = ReferenceAgent(pathlib.Path(reference_path), obs_dim, action_dim, settings)
            out["reference_plan_ms"] = 1e3 * time_steady(reference.plan, device, repeats, warmup)
            out["reference_update_ms"] = 1e3 * time_steady(reference.update, device, repeats, warmup)
            reference_total = out["reference_plan_ms"] + out["reference_update_ms"]
            for suffix in ("_compiled" if compiled else "_eager" for compiled in modes):
                out[f"speedup{suffix}"] = reference_total / (out[f"plan_ms{suffix}"] + out[f"update_ms{suffix}"])
        env = CPU_SMALL_LEARN_ENVS.get(dims)
        if env is not None and learn_steps > 0:
            learn = bench_learn(None, learn_steps, device, compile=True, env=env, **cpu_small_keywords())
            out.update({f"learn_{key}": value for key, value in learn.items()})
    return out


def _reset_compiler() -> None:
    """Forget the graphs compiled for earlier models of this process: each model instance and shape
    costs recompilations, and one process benchmarking many would reach Dynamo's recompile limit
    (beyond which it falls back to eager)."""
    th._dynamo.reset()


def _time_once(fn: Callable[[], Any], device: th.device) -> float:
    _sync(device)
    start = time.perf_counter()
    fn()
    _sync(device)
    return time.perf_counter() - start


class _StepClock(BaseCallback):
    """Records (num_timesteps, time) at every env step once the seed phase and its update burst are
    over, and the time spent in planning (``policy.act``) and in updates (``_update``) after that."""

    def __init__(self, start_after: int, device: th.device) -> None:
        super().__init__()
        self.start_after, self.device = start_after, device
        self.marks: list[tuple[int, float]] = []
        self.plan_s: list[float] = []
        self.update_s: list[float] = []

    def _init_callback(self) -> None:
        model = cast(TDMPCPC2, self.model)  # bench_learn times our models only
        policy = model.policy
        plan, update = policy.act, model._update

        def timed(fn: Callable[..., Any], into: list[float]) -> Callable[..., Any]:
            def wrapper(*args: Any, **kwargs: Any) -> Any:
                if not self.marks:  # still in the seed phase or the warm-up
                    return fn(*args, **kwargs)
                start = time.perf_counter()
                result = fn(*args, **kwargs)
                _sync(self.device)
                into.append(time.perf_counter() - start)
                return result

            return wrapper

        # Timed for this run: instance attributes in place of the methods.
        policy.act = timed(plan, self.plan_s)  # type: ignore[method-assign]
        model._update = timed(update, self.update_s)  # type: ignore[method-assign]

    def _on_step(self) -> bool:
        if self.num_timesteps > self.start_after:
            _sync(self.device)
            self.marks.append((self.num_timesteps, time.perf_counter()))
        return True

    def figures(self) -> dict[str, float]:
        """Steps/s over the marks; the plan and update calls that fell between the first and last mark."""
        (n0, t0), (n1, t1) = self.marks[0], self.marks[-1]
        steps = n1 - n0
        plans, updates = self.plan_s[:steps], self.update_s[:steps]  # those after the first mark
        plan_ms, update_ms = 1e3 * statistics.median(plans), 1e3 * statistics.median(updates)
        rate = steps / (t1 - t0)
        return {
            "steps_per_s": rate,
            "plan_ms": plan_ms,
            "update_ms": update_ms,
            "plan_update_bound": 1e3 / (plan_ms + update_ms),
            "fraction_of_bound": rate * (plan_ms + update_ms) / 1e3,
            "plan_update_share": (sum(plans) + sum(updates)) / (t1 - t0),
        }


def bench_learn(
    model_size: int | None,
    steps: int,
    device: th.device,
    seed_steps: int = 300,
    warmup: int = 3,
    compile: bool = False,
    env: str = LEARN_ENV,
    **kwargs: Any,
) -> dict[str, float]:
    """Env steps/s of ``learn`` on ``cartpole-swingup`` while planning and updating (UTD 1), set
    against the plan and update calls of the same steps.

    The clock starts ``warmup`` steps after the seed phase (whose first update runs the pretraining
    burst, and which compiles with ``compile``), and measures ``steps`` steps of planning, env step
    and one update each: ``steps_per_s``; the median ``plan_ms`` and ``update_ms`` of those steps'
    calls and ``fraction_of_bound``, the steps/s as a fraction of ``1 / (plan + update)``; and
    ``plan_update_share``, the share of the wall time spent in them (the rest is the env step, buffer
    add and sample, logging and SB3's bookkeeping). ``kwargs`` are further ``TDMPCPC2`` keywords (e.g. a
    preset). The seed phase is at least ``horizon + batch_size + 10`` steps, so that updates run from
    its end on.
    """
    if compile:
        _reset_compiler()
    policy_kwargs = {**kwargs.pop("policy_kwargs", {}), "compile": compile}
    if model_size is not None:
        kwargs["model_size"] = model_size
    buffer_size = 2 * seed_steps + warmup + steps + 1000
    model = TDMPCPC2(
        env,
        learning_starts=seed_steps,
        pretrain_steps=2,
        buffer_size=buffer_size,
        device=device,
        seed=0,
        policy_kwargs=policy_kwargs,
        **kwargs,
    )
    seed_steps = max(seed_steps, model.horizon + model.batch_size + 10)
    if seed_steps + warmup + steps >= model.buffer_size:
        raise ValueError(f"bench_learn: seed_steps={seed_steps} too large for the buffer; lower batch_size")
    model.learning_starts = seed_steps
    clock = _StepClock(seed_steps + 1 + warmup, device)
    model.learn(seed_steps + 1 + warmup + steps, callback=clock)
    return clock.figures()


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


def buffer_bytes_per_step(obs_dim: int, action_dim: int, steps: int = 10_000) -> float:
    obs_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    act_space = spaces.Box(-1.0, 1.0, (action_dim,), np.float32)
    return PlannerReplayBuffer(steps, obs_space, act_space, device="cpu").nbytes / steps


def peak_rss_mb() -> float:
    """Peak resident set size of this process (``ru_maxrss`` is KiB on Linux, bytes on macOS)."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 2**20 if sys.platform == "darwin" else rss / 2**10


def machine_description(device: th.device) -> str:
    if device.type == "cuda":
        return th.cuda.get_device_name(device)
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            model = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{model}, {os.cpu_count()} cores"


def _dims(text: str) -> tuple[int, int]:
    obs, act = text.lower().split("x")
    return int(obs), int(act)


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_tdmpc_pc2.benchmarks.benchmark", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda")
    parser.add_argument(
        "--sizes",
        type=int,
        nargs="*",
        default=[1, 5],
        help="model sizes (MODEL_SIZES keys; none: only the cpu_small rows)",
    )
    parser.add_argument("--dims", type=_dims, nargs="+", default=[(151, 61), (5, 1)], help="OBSxACT, e.g. 151x61")
    parser.add_argument("--n-envs", type=int, nargs="+", default=[1, 8], help="planning batch sizes")
    parser.add_argument("--repeats", type=int, default=7, help="timed runs per figure (median)")
    parser.add_argument("--warmup", type=int, default=3, help="untimed runs before each figure")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: all cores)")
    parser.add_argument("--learn-steps", type=int, default=30, help="timed learn steps after the seed phase")
    parser.add_argument("--skip-learn", action="store_true", help="skip the learn steps/s figures")
    parser.add_argument(
        "--compile",
        choices=["off", "on", "both"],
        default=None,
        help="measure eager, compiled (policy_kwargs compile=True) or both (default; off with --quick)",
    )
    parser.add_argument(
        "--compile-time",
        nargs="*",
        default=None,
        metavar="SIZE:OBSxACT",
        help="cold- and warm-cache compile time of these configs in fresh processes; SIZE may be "
        "cpu_small (default: cpu_small:5x1 1:151x61 5:151x61; give none to skip)",
    )
    parser.add_argument(
        "--memory",
        default=None,
        metavar="SIZE:OBSxACT:STEPS",
        help="peak RSS of a learn with a full buffer of STEPS synthetic steps (default "
        "5:151x61:1000000, none with --quick; '' to skip)",
    )
    parser.add_argument(
        "--cpu-small",
        type=_dims,
        nargs="*",
        default=None,
        metavar="OBSxACT",
        help="the cpu_small configuration at one thread for these dims: plan, update, the reference "
        "agent beside them (--reference-path) and learn steps/s (default 5x1 151x61; none with "
        "--quick; give none to skip)",
    )
    parser.add_argument(
        "--reference-path",
        default=None,
        metavar="DIR",
        help="a checkout of the reference agent (DarthUtopian/tdmpc_square_public) to time beside ours",
    )
    parser.add_argument(
        "--cpu-small-learn-steps",
        type=int,
        default=300,
        help="timed learn steps of the cpu_small rows after the seed phase (0 skips them)",
    )
    parser.add_argument("--compile-time-child", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--memory-child", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--quick", action="store_true", help="1 repeat, no warm-up (smoke test; figures are rough)")
    parser.add_argument("--machine", default=None, help="machine description for the markdown")
    parser.add_argument("--markdown", default=None, metavar="PATH", help="rewrite the benchmark section of PATH")
    args = parser.parse_args(argv)
    if args.quick:
        args.repeats, args.warmup, args.learn_steps = 1, 0, min(args.learn_steps, 3)
    if args.compile_time is None:
        args.compile_time = [] if args.quick else [f"{CPU_SMALL}:5x1", "1:151x61", "5:151x61"]
    if args.cpu_small is None:
        args.cpu_small = [] if args.quick else [(5, 1), (151, 61)]
    if args.compile is None:
        args.compile = "off" if args.quick else "both"
    if args.memory is None:
        args.memory = "" if args.quick else "5:151x61:1000000"
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    return args


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Run every measurement; print the table as it goes; return all figures."""
    device = th.device(args.device)
    keep_freed_memory()  # as learn() does
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    th.set_num_threads(args.threads or cores)
    th.manual_seed(0)
    load_before = os.getloadavg()
    probe = MatmulProbe(device)
    peak = probe.measure(max(args.repeats, 3), args.warmup + 1)
    print(f"device {device} ({machine_description(device)}), torch {th.__version__}, {th.get_num_threads()} threads")
    print(f"load average {load_before[0]:.2f} {load_before[1]:.2f} {load_before[2]:.2f}")
    print(f"dense fp32 matmul throughput: {peak:.1f} GFLOP/s (shapes {PROBE_SHAPES})")
    modes = {"off": [False], "on": [True], "both": [False, True]}[args.compile]
    configs: dict[str, dict[str, float]] = {}
    for size in args.sizes:
        for obs_dim, action_dim in args.dims:
            for compiled in modes:
                key = f"{size}M_{obs_dim}x{action_dim}" + ("_compiled" if compiled else "")
                figures = bench_config(
                    size,
                    obs_dim,
                    action_dim,
                    args.n_envs,
                    device,
                    probe,
                    args.repeats,
                    args.warmup,
                    args.batch_size,
                    compile=compiled,
                )
                configs[key] = figures
                plans = "  ".join(
                    f"plan n{n}: {figures[f'plan_ms_n{n}']:.1f} ms ({figures[f'plan_ratio_n{n}']:.2f}x, "
                    f"layers {figures[f'plan_layer_ratio_n{n}']:.2f}x)"
                    for n in args.n_envs
                )
                print(
                    f"{key:>21}  {plans}  update: {figures['update_ms']:.1f} ms ({figures['update_ratio']:.2f}x, "
                    f"layers {figures['update_layer_ratio']:.2f}x; CPU share {figures['update_cpu_share']:.2f})"
                )
    learn: dict[str, dict[str, float]] = {}
    if not args.skip_learn:  # the CPU demo preset's plan and update too, for its learn figure
        for compiled in modes:
            configs["cpu-demo_5x1" + ("_compiled" if compiled else "")] = bench_config(
                None, 5, 1, [1], device, probe, args.repeats, args.warmup, None, compile=compiled, preset="cpu-demo"
            )
        runs: list[tuple[str, int | None, dict[str, Any]]] = [(f"{size}M", size, {}) for size in args.sizes]
        runs.append(("cpu-demo", None, {"preset": "cpu-demo"}))
        for name, size, kwargs in runs:
            for compiled in modes:
                key = f"{name}_{LEARN_ENV}" + ("_compiled" if compiled else "")
                entry = bench_learn(size, args.learn_steps, device, compile=compiled, **kwargs)
                reference = configs.get(f"{name}_5x1" + ("_compiled" if compiled else ""))
                if reference is not None:  # the isolated plan + update of the cartpole dims, for comparison
                    entry["isolated_plan_update_ms"] = reference["plan_ms_n1"] + reference["update_ms"]
                learn[key] = entry
                print(
                    f"learn {key}: {entry['steps_per_s']:.2f} env steps/s, plan {entry['plan_ms']:.1f} ms + update "
                    f"{entry['update_ms']:.1f} ms per step: {entry['fraction_of_bound']:.2f} of 1/(plan + update), "
                    f"{entry['plan_update_share']:.2f} of the time in them"
                )
    cpu_small: dict[str, dict[str, float]] = {}
    for obs_dim, action_dim in args.cpu_small:
        key = f"{obs_dim}x{action_dim}"
        entry = cpu_small[key] = bench_cpu_small(
            (obs_dim, action_dim),
            device,
            args.repeats,
            args.warmup,
            args.cpu_small_learn_steps,
            args.reference_path,
        )
        line = ", ".join(
            f"{name} {value:.2f}"
            for name, value in entry.items()
            if name.endswith("_ms_eager")
            or name.endswith("_ms_compiled")
            or name.startswith("reference")
            or name.startswith("speedup")
            or name in ("learn_steps_per_s", "learn_fraction_of_bound")
        )
        print(f"cpu_small {key} (1 thread): {line}")
    compile_times: dict[str, dict[str, float]] = {}
    for spec in args.compile_time:
        size, dims = spec.split(":")
        threads = 1 if size == CPU_SMALL else th.get_num_threads()
        with tempfile.TemporaryDirectory(prefix="inductor-cache-") as cache:
            cold = compile_seconds(size if size == CPU_SMALL else int(size), *_dims(dims), cache, threads)
            warm = compile_seconds(size if size == CPU_SMALL else int(size), *_dims(dims), cache, threads)
        compile_times[f"{size}_{dims}" if size == CPU_SMALL else f"{size}M_{dims}"] = {
            "cold_plan_s": cold["plan_s"],
            "cold_update_s": cold["update_s"],
            "warm_plan_s": warm["plan_s"],
            "warm_update_s": warm["update_s"],
        }
        print(
            f"compile {size}M {dims}: cold plan {cold['plan_s']:.1f} s, update {cold['update_s']:.1f} s; "
            f"warm plan {warm['plan_s']:.1f} s, update {warm['update_s']:.1f} s"
        )
    memory: dict[str, float] = {}
    if args.memory:
        size, dims, steps = args.memory.split(":")
        memory = {"config": args.memory, **learn_peak_rss_mb(int(size), *_dims(dims), int(steps), th.get_num_threads())}
        print(
            f"learn with a full {steps}-step {dims} buffer at {size}M: peak RSS {memory['peak_rss_mb']:.0f} MB "
            f"(buffer {memory['buffer_gb']:.3f} GB)"
        )
    buffers = {f"{o}x{a}": buffer_bytes_per_step(o, a) for o, a in args.dims}
    for dims, nbytes in buffers.items():
        within = "within" if nbytes * 1e6 <= BUFFER_LIMIT_BYTES else "OVER"
        print(f"buffer {dims}: {nbytes:.0f} bytes/step, {nbytes * 1e6 / 1e9:.3f} GB per 1M steps ({within} 1.4 GB)")
    load_after = os.getloadavg()
    results: dict[str, Any] = {
        "device": str(device),
        "machine": args.machine or machine_description(device),
        "torch": th.__version__,
        "threads": th.get_num_threads(),
        "repeats": args.repeats,
        "matmul_gflops": peak,
        "matmul_gflops_run_median": statistics.median(probe.samples),
        "configs": configs,
        "learn": learn,
        "cpu_small": cpu_small,
        "reference_path": args.reference_path,
        "compile_seconds": compile_times,
        "learn_memory": memory,
        "peak_rss_mb": peak_rss_mb(),
        "buffer_bytes_per_step": buffers,
        "buffer_gb_1m_steps": {k: v * 1e6 / 1e9 for k, v in buffers.items()},
        "buffer_1m_within_1p4gb": {k: v * 1e6 <= BUFFER_LIMIT_BYTES for k, v in buffers.items()},
        "load_average": [round(x, 2) for x in (*load_before, *load_after)],
    }
    for suffix in ("", "_compiled"):
        headline = configs.get("5M_151x61" + suffix) or next(
            (c for k, c in configs.items() if k.endswith("_compiled") == bool(suffix)), None
        )
        if headline is not None:
            results.update(
                {
                    f"plan_ms{suffix}": headline["plan_ms_n1"],
                    f"plan_ratio{suffix}": headline["plan_ratio_n1"],
                    f"update_ms{suffix}": headline["update_ms"],
                    f"update_ratio{suffix}": headline["update_ratio"],
                }
            )
    if device.type == "cuda":
        results["peak_gpu_mb"] = th.cuda.max_memory_allocated(device) / 2**20
    print(f"peak RSS {results['peak_rss_mb']:.0f} MB; load average after {load_after[0]:.2f}")
    return results


def markdown_section(results: dict[str, Any], command: str) -> str:
    """The generated part of the BENCHMARKS.md section (between the markers)."""
    configs = results["configs"].values()
    n_envs = sorted({int(k.rsplit("_n", 1)[1]) for c in configs for k in c if k.startswith("plan_ms_n")})
    head = [
        "config",
        *[f"plan n={n} ms/call (ms/action)" for n in n_envs],
        *[f"plan n={n} ratio (best run; layer shapes)" for n in n_envs],
        "update ms",
        "update ratio (best run; layer shapes)",
        "plan GFLOP (n=1)",
        "update GFLOP",
        f"CPU share (plan {', '.join(f'n={n}' for n in n_envs)}; update)",
    ]
    rows = ["| " + " | ".join(head) + " |", "|---" + "|---:" * (len(head) - 1) + "|"]
    for key, c in results["configs"].items():
        cells = [f"`{key}`"]
        cells += [
            f"{c[f'plan_ms_n{n}']:.0f} ({c[f'plan_ms_per_action_n{n}']:.0f})" if f"plan_ms_n{n}" in c else "–"
            for n in n_envs
        ]
        cells += [
            f"{c[f'plan_ratio_n{n}']:.2f}× ({c[f'plan_ratio_best_n{n}']:.2f}×; {c[f'plan_layer_ratio_n{n}']:.2f}×)"
            if f"plan_ms_n{n}" in c
            else "–"
            for n in n_envs
        ]
        cells += [
            f"{c['update_ms']:.0f}",
            f"{c['update_ratio']:.2f}× ({c['update_ratio_best']:.2f}×; {c['update_layer_ratio']:.2f}×)",
        ]
        shares = ", ".join(f"{c[f'plan_cpu_share_n{n}']:.2f}" if f"plan_ms_n{n}" in c else "–" for n in n_envs)
        cells += [f"{c['plan_gflop']:.1f}", f"{c['update_gflop']:.1f}", f"{shares}; {c['update_cpu_share']:.2f}"]
        rows.append("| " + " | ".join(cells) + " |")
    load = results["load_average"]
    lines = [
        "Command:",
        "",
        "```bash",
        command,
        "```",
        "",
        f"Machine: {results['machine']}; device `{results['device']}`, torch {results['torch']}, "
        f"{results['threads']} threads; load average {load[0]:.2f} before, {load[3]:.2f} after; "
        f"medians of {results['repeats']} runs. Dense fp32 matmul throughput "
        f"{results['matmul_gflops']:.0f} GFLOP/s at the start (median of all probes "
        f"{results['matmul_gflops_run_median']:.0f} GFLOP/s).",
        "",
        *rows,
        "",
    ]
    if results["learn"]:
        lines += [
            "| `learn` (cartpole-swingup) | env steps/s | plan + update ms per step (isolated, above) "
            "| 1 / (plan + update) | fraction | time in plan + update |",
            "|---|---:|---:|---:|---:|---:|",
        ]
        for key, e in results["learn"].items():
            isolated = e.get("isolated_plan_update_ms")
            isolated_text = "" if isolated is None else f" ({isolated:.0f})"
            lines.append(
                f"| `{key}` | {e['steps_per_s']:.2f} | {e['plan_ms'] + e['update_ms']:.0f}{isolated_text} | "
                f"{e['plan_update_bound']:.2f} | {e['fraction_of_bound']:.2f} | {e['plan_update_share']:.2f} |"
            )
        lines.append("")
    small = results.get("cpu_small") or {}
    if small:
        lines += cpu_small_rows(small)
    for key, t in results["compile_seconds"].items():
        lines.append(
            f"- compile time `{key}` (first plan; first update): cold cache {t['cold_plan_s']:.0f} s; "
            f"{t['cold_update_s']:.0f} s, warm cache {t['warm_plan_s']:.0f} s; {t['warm_update_s']:.0f} s"
        )
    memory = results.get("learn_memory") or {}
    if memory:
        lines.append(
            f"- peak RSS of `learn` with a full buffer (`{memory['config']}`: size, dims, steps): "
            f"{memory['peak_rss_mb']:.0f} MB, of which the buffer {memory['buffer_gb']:.3f} GB "
            f"({memory['buffer_bytes_per_step']:.0f} bytes per step)"
        )
    for dims, nbytes in results["buffer_bytes_per_step"].items():
        within = "within" if nbytes * 1e6 <= BUFFER_LIMIT_BYTES else "over"
        lines.append(
            f"- replay buffer {dims}: {nbytes:.0f} bytes per stored step, {nbytes * 1e6 / 1e9:.3f} GB per 1M "
            f"steps ({within} the paper's 1.4 GB)"
        )
    lines.append(f"- peak RSS of the benchmark process: {results['peak_rss_mb']:.0f} MB")
    return "\n".join(lines)


def cpu_small_rows(small: dict[str, dict[str, float]]) -> list[str]:
    """The markdown table of the cpu_small rows (ours, the reference, the speed-up; learn steps/s)."""
    lines = [
        "| cpu_small, 1 thread | plan ms | update ms | reference plan ms | reference update ms "
        "| speed-up of plan + update |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for dims, e in small.items():
        for mode in (m for m in ("compiled", "eager") if f"plan_ms_{m}" in e):
            reference = (
                [f"{e['reference_plan_ms']:.1f}", f"{e['reference_update_ms']:.1f}", f"{e[f'speedup_{mode}']:.1f}×"]
                if "reference_plan_ms" in e
                else ["–", "–", "–"]
            )
            lines.append(
                f"| `{dims}` {mode} | {e[f'plan_ms_{mode}']:.2f} | {e[f'update_ms_{mode}']:.2f} | "
                + " | ".join(reference)
                + " |"
            )
    lines += [
        "",
        "| cpu_small `learn`, 1 thread, compiled | env steps/s | plan + update ms per step | 1 / (plan + update) "
        "| fraction | time in plan + update |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for dims, e in small.items():
        if "learn_steps_per_s" in e:
            env = CPU_SMALL_LEARN_ENVS.get(_dims(dims), dims)
            lines.append(
                f"| `{env}` | {e['learn_steps_per_s']:.0f} | {e['learn_plan_ms'] + e['learn_update_ms']:.2f} | "
                f"{e['learn_plan_update_bound']:.0f} | {e['learn_fraction_of_bound']:.2f} | "
                f"{e['learn_plan_update_share']:.2f} |"
            )
    return [*lines, ""]


def write_markdown(path: str, results: dict[str, Any], command: str) -> None:
    """Replace the text between the markers in ``path``; add the section (first) when it has none."""
    body = f"{MARK_START}\n{markdown_section(results, command)}\n{MARK_END}"
    text = open(path).read() if os.path.exists(path) else "# Benchmarks\n"
    if MARK_START in text and MARK_END in text:
        before, rest = text.split(MARK_START, 1)
        text = before + body + rest.split(MARK_END, 1)[1]
    else:
        section = f"{SECTION_TITLE}\n\n{body}\n\n"
        index = text.find("\n## ")
        text = text.rstrip("\n") + "\n\n" + section if index < 0 else text[: index + 1] + section + text[index + 1 :]
    with open(path, "w") as f:
        f.write(text)


def _json_safe(value: Any) -> Any:
    """``value`` with non-finite floats as ``None`` (strict JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    if args.compile_time_child or args.memory_child:  # a measurement in a fresh process
        th.set_num_threads(args.threads or 1)
        child = (
            _compile_time_child(args.compile_time_child)
            if args.compile_time_child
            else _memory_child(args.memory_child)
        )
        print(json.dumps(child))
        return child
    results = run(args)
    command = "python -m sb3_tdmpc_pc2.benchmarks.benchmark " + shlex.join(sys.argv[1:] if argv is None else argv)
    results["command"] = command.strip()
    if args.markdown:
        write_markdown(args.markdown, results, results["command"])
    print(json.dumps(_json_safe(results), sort_keys=True, allow_nan=False))
    return results


if __name__ == "__main__":
    main()
