"""Speed and memory benchmark of TD-M(PC)^2: ``python -m sb3_tdmpc_pc2.benchmark``.

For each model size and (obs_dim, action_dim) it times MPPI planning (``TDMPCPolicy.act``, per call
and per action, for each ``n_envs``) and one update (``TDMPCPC2._update``: world-model step, policy
step, target update) and sets each against its *compute limit*: the canonical matmul FLOPs of
:mod:`sb3_tdmpc_pc2.flops` divided by the machine's dense fp32 matmul throughput. The throughput is
probed between the timed runs of every measurement (the same threads and device), so load from
other processes slows both alike and partly cancels in the ratio ``measured / limit``. It also
reports ``learn`` env steps/s on ``cartpole-swingup`` (5 obs, 1 action) after the seed phase, peak
RSS, and replay-buffer bytes per stored step. Figures are medians after warm-up.

The last line of output is one JSON object with every figure; ``--markdown BENCHMARKS.md``
rewrites the section between ``<!-- benchmark:start -->`` and ``<!-- benchmark:end -->``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback

from sb3_tdmpc_pc2.algorithm import TDMPCPC2
from sb3_tdmpc_pc2.buffer import PlannerReplayBuffer
from sb3_tdmpc_pc2.flops import NetworkShapes, plan_flops, update_flops

MARK_START, MARK_END = "<!-- benchmark:start -->", "<!-- benchmark:end -->"
SECTION_TITLE = "## Planner and update (python -m sb3_tdmpc_pc2.benchmark)"
#: (rows, in, out) of the matmuls that probe throughput: the planner's and the update's typical shapes
PROBE_SHAPES = ((512, 512, 512), (768, 573, 512), (4096, 512, 512))
LEARN_ENV = "cartpole-swingup"
#: the paper's memory figure for a 1M-step h1hand buffer
BUFFER_LIMIT_BYTES = 1.4e9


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


def _build(obs_dim: int, action_dim: int, model_size: int, device: th.device, batch_size: int) -> TDMPCPC2:
    env = SyntheticEnv(obs_dim, action_dim)
    return TDMPCPC2(
        env, model_size=model_size, buffer_size=4096, learning_starts=0, discount=0.99, batch_size=batch_size,
        device=device, seed=0,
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
        buffer.add(obs, next_obs, action, rng.standard_normal(1).astype(np.float32), done, infos,
                   plan_mean=np.clip(action + 0.1, -1, 1), plan_std=np.full_like(action, 0.5))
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


def bench_config(
    model_size: int, obs_dim: int, action_dim: int, n_envs_list: Sequence[int], device: th.device,
    probe: MatmulProbe, repeats: int, warmup: int, batch_size: int,
) -> dict[str, float]:
    """Plan and update latency of one (size, dims) configuration, with FLOPs and ratios."""
    model = _build(obs_dim, action_dim, model_size, device, batch_size)
    policy, config = model.policy, model.planner_config
    shapes = NetworkShapes.from_world_model(policy.world_model)
    out: dict[str, float] = {"iterations": config.iterations, "num_q": shapes.num_q}
    policy.set_training_mode(False)
    for n_envs in n_envs_list:
        obs = th.randn(n_envs, obs_dim, device=device)
        state = {"warm": th.zeros(n_envs, config.horizon, action_dim, device=device)}

        def act() -> None:
            state["warm"] = policy.act(obs, state["warm"], deterministic=True).warm_start

        timing = time_with_probe(act, probe, repeats, warmup)
        flops = plan_flops(shapes, config, n_envs)
        out.update({f"{name}_n{n_envs}": value for name, value in _figures("plan", timing, flops).items()})
        out[f"plan_ms_per_action_n{n_envs}"] = 1e3 * timing.median_s / n_envs
    _fill(model.replay_buffer, max(2 * batch_size, 600))
    policy.set_training_mode(True)
    timing = time_with_probe(lambda: model._update(batch_size), probe, repeats, warmup)
    out.update(_figures("update", timing, update_flops(shapes, batch_size, config.horizon)))
    out["plan_gflop"] = out.get("plan_gflop_n1", float("nan"))
    return out


class _StepClock(BaseCallback):
    """Records (num_timesteps, time) at every env step once the seed phase and its update burst are over."""

    def __init__(self, start_after: int, device: th.device) -> None:
        super().__init__()
        self.start_after, self.device, self.marks = start_after, device, []

    def _on_step(self) -> bool:
        if self.num_timesteps > self.start_after:
            _sync(self.device)
            self.marks.append((self.num_timesteps, time.perf_counter()))
        return True


def bench_learn(model_size: int, steps: int, device: th.device, seed_steps: int = 100, warmup: int = 3) -> float:
    """Env steps/s of ``learn`` on ``cartpole-swingup`` while planning and updating (UTD 1).

    The clock starts ``warmup`` steps after the seed phase (whose first update runs the pretraining
    burst), and measures ``steps`` steps of planning, env step and one update each.
    """
    model = TDMPCPC2(LEARN_ENV, model_size=model_size, learning_starts=seed_steps, pretrain_steps=2,
                     buffer_size=seed_steps + warmup + steps + 10, device=device, seed=0)
    clock = _StepClock(seed_steps + 1 + warmup, device)
    model.learn(seed_steps + 1 + warmup + steps, callback=clock)
    (n0, t0), (n1, t1) = clock.marks[0], clock.marks[-1]
    return (n1 - n0) / (t1 - t0)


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
    parser = argparse.ArgumentParser(prog="python -m sb3_tdmpc_pc2.benchmark", description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda")
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 5], help="model sizes (MODEL_SIZES keys)")
    parser.add_argument("--dims", type=_dims, nargs="+", default=[(151, 61), (5, 1)], help="OBSxACT, e.g. 151x61")
    parser.add_argument("--n-envs", type=int, nargs="+", default=[1, 8], help="planning batch sizes")
    parser.add_argument("--repeats", type=int, default=7, help="timed runs per figure (median)")
    parser.add_argument("--warmup", type=int, default=3, help="untimed runs before each figure")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: all cores)")
    parser.add_argument("--learn-steps", type=int, default=30, help="timed learn steps after the seed phase")
    parser.add_argument("--skip-learn", action="store_true", help="skip the learn steps/s figure")
    parser.add_argument("--quick", action="store_true", help="1 repeat, no warm-up (smoke test; figures are rough)")
    parser.add_argument("--machine", default=None, help="machine description for the markdown")
    parser.add_argument("--markdown", default=None, metavar="PATH", help="rewrite the benchmark section of PATH")
    args = parser.parse_args(argv)
    if args.quick:
        args.repeats, args.warmup, args.learn_steps = 1, 0, min(args.learn_steps, 3)
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    return args


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Run every measurement; print the table as it goes; return all figures."""
    device = th.device(args.device)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    th.set_num_threads(args.threads or cores)
    th.manual_seed(0)
    load_before = os.getloadavg()
    probe = MatmulProbe(device)
    peak = probe.measure(max(args.repeats, 3), args.warmup + 1)
    print(f"device {device} ({machine_description(device)}), torch {th.__version__}, {th.get_num_threads()} threads")
    print(f"load average {load_before[0]:.2f} {load_before[1]:.2f} {load_before[2]:.2f}")
    print(f"dense fp32 matmul throughput: {peak:.1f} GFLOP/s (shapes {PROBE_SHAPES})")
    configs: dict[str, dict[str, float]] = {}
    for size in args.sizes:
        for obs_dim, action_dim in args.dims:
            key = f"{size}M_{obs_dim}x{action_dim}"
            figures = bench_config(size, obs_dim, action_dim, args.n_envs, device, probe, args.repeats,
                                   args.warmup, args.batch_size)
            configs[key] = figures
            plans = "  ".join(
                f"plan n{n}: {figures[f'plan_ms_n{n}']:.1f} ms ({figures[f'plan_ms_per_action_n{n}']:.1f} ms/action, "
                f"{figures[f'plan_ratio_n{n}']:.2f}x, best {figures[f'plan_ratio_best_n{n}']:.2f}x)"
                for n in args.n_envs
            )
            print(f"{key:>12}  {plans}  update: {figures['update_ms']:.1f} ms ({figures['update_ratio']:.2f}x, "
                  f"best {figures['update_ratio_best']:.2f}x; CPU share {figures['update_cpu_share']:.2f})")
    learn: dict[str, float] = {}
    if not args.skip_learn:
        for size in args.sizes:
            learn[f"{size}M_{LEARN_ENV}"] = rate = bench_learn(size, args.learn_steps, device)
            print(f"learn {size}M {LEARN_ENV}: {rate:.2f} env steps/s")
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
        "learn_steps_per_s": learn,
        "peak_rss_mb": peak_rss_mb(),
        "buffer_bytes_per_step": buffers,
        "buffer_gb_1m_steps": {k: v * 1e6 / 1e9 for k, v in buffers.items()},
        "buffer_1m_within_1p4gb": {k: v * 1e6 <= BUFFER_LIMIT_BYTES for k, v in buffers.items()},
        "load_average": [round(x, 2) for x in (*load_before, *load_after)],
    }
    headline = configs.get("5M_151x61") or next(iter(configs.values()), None)
    if headline is not None and "plan_ms_n1" in headline:
        results.update(plan_ms=headline["plan_ms_n1"], plan_ratio=headline["plan_ratio_n1"])
    if headline is not None:
        results.update(update_ms=headline["update_ms"], update_ratio=headline["update_ratio"])
    if device.type == "cuda":
        results["peak_gpu_mb"] = th.cuda.max_memory_allocated(device) / 2**20
    print(f"peak RSS {results['peak_rss_mb']:.0f} MB; load average after {load_after[0]:.2f}")
    return results


def markdown_section(results: dict[str, Any], command: str) -> str:
    """The generated part of the BENCHMARKS.md section (between the markers)."""
    configs = results["configs"].values()
    n_envs = sorted({int(k.rsplit("_n", 1)[1]) for c in configs for k in c if k.startswith("plan_ms_n")})
    head = ["config", *[f"plan n={n} ms/call (ms/action)" for n in n_envs],
            *[f"plan n={n} ratio (best run)" for n in n_envs],
            "update ms", "update ratio (best run)", "plan GFLOP (n=1)", "update GFLOP",
            f"CPU share (plan {', '.join(f'n={n}' for n in n_envs)}; update)"]
    rows = ["| " + " | ".join(head) + " |", "|---" + "|---:" * (len(head) - 1) + "|"]
    for key, c in results["configs"].items():
        cells = [f"`{key}`"]
        cells += [f"{c[f'plan_ms_n{n}']:.0f} ({c[f'plan_ms_per_action_n{n}']:.0f})" for n in n_envs]
        cells += [f"{c[f'plan_ratio_n{n}']:.2f}× ({c[f'plan_ratio_best_n{n}']:.2f}×)" for n in n_envs]
        cells += [f"{c['update_ms']:.0f}", f"{c['update_ratio']:.2f}× ({c['update_ratio_best']:.2f}×)"]
        shares = ", ".join(f"{c[f'plan_cpu_share_n{n}']:.2f}" for n in n_envs)
        cells += [f"{c['plan_gflop']:.1f}", f"{c['update_gflop']:.1f}", f"{shares}; {c['update_cpu_share']:.2f}"]
        rows.append("| " + " | ".join(cells) + " |")
    load = results["load_average"]
    lines = [
        "Command:", "", "```bash", command, "```", "",
        f"Machine: {results['machine']}; device `{results['device']}`, torch {results['torch']}, "
        f"{results['threads']} threads; load average {load[0]:.2f} before, {load[3]:.2f} after; "
        f"medians of {results['repeats']} runs. Dense fp32 matmul throughput "
        f"{results['matmul_gflops']:.0f} GFLOP/s at the start (median of all probes "
        f"{results['matmul_gflops_run_median']:.0f} GFLOP/s).", "", *rows, "",
    ]
    for key, rate in results["learn_steps_per_s"].items():
        lines.append(f"- `learn` on {key}: {rate:.2f} env steps/s (planning + one update per step, "
                     "after the seed phase)")
    for dims, nbytes in results["buffer_bytes_per_step"].items():
        within = "within" if nbytes * 1e6 <= BUFFER_LIMIT_BYTES else "over"
        lines.append(f"- replay buffer {dims}: {nbytes:.0f} bytes per stored step, {nbytes * 1e6 / 1e9:.3f} GB per 1M "
                     f"steps ({within} the paper's 1.4 GB)")
    lines.append(f"- peak RSS of the benchmark process: {results['peak_rss_mb']:.0f} MB")
    return "\n".join(lines)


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
    results = run(args)
    command = "python -m sb3_tdmpc_pc2.benchmark " + " ".join(sys.argv[1:] if argv is None else argv)
    results["command"] = command.strip()
    if args.markdown:
        write_markdown(args.markdown, results, results["command"])
    print(json.dumps(_json_safe(results), sort_keys=True, allow_nan=False))
    return results


if __name__ == "__main__":
    main()
