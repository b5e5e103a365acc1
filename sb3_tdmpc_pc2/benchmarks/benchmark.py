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
import json
import os
import statistics
import tempfile
from collections.abc import Sequence
from typing import Any

import torch as th

from sb3_tdmpc_pc2.allocator import keep_freed_memory
from sb3_tdmpc_pc2.benchmarks.benches import CPU_SMALL, LEARN_ENV, bench_config, bench_cpu_small, bench_learn
from sb3_tdmpc_pc2.benchmarks.children import _compile_time_child, _memory_child, compile_seconds, learn_peak_rss_mb
from sb3_tdmpc_pc2.benchmarks.machine import command_line, machine_description, peak_rss_mb, provenance
from sb3_tdmpc_pc2.benchmarks.probes import PROBE_SHAPES, MatmulProbe
from sb3_tdmpc_pc2.benchmarks.report import _json_safe, write_markdown
from sb3_tdmpc_pc2.benchmarks.synthetic import BUFFER_LIMIT_BYTES, _dims, buffer_bytes_per_step
from sb3_tdmpc_pc2.presets import choose_threads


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
    choose_threads(args.threads or cores)  # the models keep it (learn's one-thread default is not applied)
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


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    if args.compile_time_child or args.memory_child:  # a measurement in a fresh process
        choose_threads(args.threads or 1)
        child = (
            _compile_time_child(args.compile_time_child)
            if args.compile_time_child
            else _memory_child(args.memory_child)
        )
        print(json.dumps(child))
        return child
    results = run(args)
    # the commit, CPU, torch and command of every JSON (its own "machine", --machine's label where given, stays)
    results = {**provenance(command_line("sb3_tdmpc_pc2.benchmarks.benchmark", argv)), **results}
    if args.markdown:
        write_markdown(args.markdown, results, results["command"])
    print(json.dumps(_json_safe(results), sort_keys=True, allow_nan=False))
    return results


def cli() -> None:
    """The console script (``tdmpcpc2-benchmark``): :func:`main`, its return value dropped (a script exits 0)."""
    main()


if __name__ == "__main__":
    cli()
