"""Where a small model's step goes: ``python -m sb3_tdmpc_pc2.benchmarks.profile_small [--env ENV] [--steps N]``.

Profiles the cpu_small configuration (``zoo_configs/cpu_small``) compiled, at one torch thread:

* one plan and one update with ``torch.profiler`` (Inductor's kernels profiled one by one), split into
  matmuls (MKL, called from the compiled graph), Inductor's fused kernels, the graph's own C++ wrapper
  (allocation, argument handling), Dynamo and AOTAutograd's Python entry, and other ATen calls;
* ``learn`` after the seed phase with ``cProfile``, split into the plan, the update (its replay sampling
  apart), storing the transition, the env step, training-mode switches and the rest (SB3's collection
  loop, logging, callbacks).

Figures are milliseconds per call (per env step for ``learn``); profilers add their own overhead, so the
shares matter more than the sums. The last line of output is a JSON object with every figure, the commit, the
machine (CPU model and cores), torch's version and the command.
"""

from __future__ import annotations

import argparse
import collections
import cProfile
import json
import pstats
import time
from collections.abc import Callable, Sequence
from typing import Any

import torch as th

from sb3_tdmpc_pc2.algorithm import TDMPCPC2
from sb3_tdmpc_pc2.benchmarks.benches import cpu_small_keywords
from sb3_tdmpc_pc2.benchmarks.machine import command_line, provenance
from sb3_tdmpc_pc2.benchmarks.synthetic import _build, _fill


def _category(name: str) -> str:
    if "cpp_fused" in name:
        return "fused kernels"
    if name.startswith("aoti_torch_cpu_") and any(op in name for op in ("mm", "addmm", "bmm", "baddbmm")):
        return "matmuls"
    if name.startswith("## Call CompiledFxGraph"):
        return "graph wrapper (C++)"
    if any(key in name for key in ("TorchDynamo", "Torch-Compiled Region", "AOTDispatcher", "CompiledFunction")):
        return "Dynamo / AOTAutograd entry"
    return "other ATen calls"


def kernel_breakdown(fn: Callable[[], Any], calls: int) -> dict[str, float]:
    """Self CPU milliseconds per call of ``fn`` by category (see the module docstring)."""
    import torch._inductor.config as inductor_config
    from torch.profiler import ProfilerActivity, profile

    assert inductor_config.cpp.enable_kernel_profile, "set before compiling"
    for _ in range(5):
        fn()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(calls):
            fn()
    totals: dict[str, float] = collections.defaultdict(float)
    counts: dict[str, float] = collections.defaultdict(float)
    for event in prof.key_averages():
        category = _category(event.key)
        totals[category] += event.self_cpu_time_total / 1e3 / calls
        counts[category] += event.count / calls
    out = {f"{key} ms": value for key, value in sorted(totals.items())}
    out.update({f"{key} calls": value for key, value in sorted(counts.items())})
    return out


def _cumulative(stats: pstats.Stats, file_part: str, function: str) -> float:
    # Stats.stats: set by the constructor, absent from typeshed's stub
    return sum(
        entry[3]
        for (path, _, name), entry in stats.stats.items()  # type: ignore[attr-defined]
        if name == function and file_part in path
    )


def learn_breakdown(env: str, steps: int) -> dict[str, float]:
    """Milliseconds per env step of ``learn`` after the seed phase, by part (cProfile)."""
    model = TDMPCPC2(
        env, learning_starts=300, pretrain_steps=2, seed=0, **cpu_small_keywords(), policy_kwargs=dict(compile=True)
    )
    model.learn(400)  # seed phase, burst, compilation
    model.learn(100, reset_num_timesteps=False)
    profiler = cProfile.Profile()
    start = time.perf_counter()
    profiler.runcall(model.learn, steps, reset_num_timesteps=False)
    wall = time.perf_counter() - start
    stats = pstats.Stats(profiler)
    parts = {
        "plan (policy.act)": _cumulative(stats, "sb3_tdmpc_pc2/policy.py", "act"),
        "update (_update, without sampling)": _cumulative(stats, "sb3_tdmpc_pc2/update.py", "_update")
        - _cumulative(stats, "sb3_tdmpc_pc2/buffer.py", "sample"),
        "replay sampling": _cumulative(stats, "sb3_tdmpc_pc2/buffer.py", "sample"),
        "store transition": _cumulative(stats, "sb3_tdmpc_pc2/algorithm.py", "_store_transition"),
        "env step": _cumulative(stats, "vec_env/dummy_vec_env.py", "step_wait"),
        "training-mode switches": _cumulative(stats, "sb3_tdmpc_pc2/policy.py", "set_training_mode"),
    }
    total = _cumulative(stats, "common/off_policy_algorithm.py", "learn")
    parts["rest (SB3 loop, logging, callbacks)"] = total - sum(parts.values())
    out = {f"{key} ms": 1e3 * value / steps for key, value in parts.items()}
    out["total ms (under cProfile)"] = 1e3 * total / steps
    out["steps/s (under cProfile)"] = steps / wall
    return out


def profile(env_id: str, dims: str, steps: int, calls: int) -> dict[str, Any]:
    """The figures of :func:`main`: the plan's and the update's kernel breakdown at ``dims`` (``OBSxACT``), ``calls``
    calls each, and ``learn``'s on ``env_id`` over ``steps`` steps, at one torch thread."""
    import torch._inductor.config as inductor_config

    inductor_config.cpp.enable_kernel_profile = True  # each Inductor kernel as a profiler event
    th.set_num_threads(1)
    obs_dim, action_dim = (int(x) for x in dims.split("x"))
    model = _build(obs_dim, action_dim, None, th.device("cpu"), None, compile=True, **cpu_small_keywords())
    obs, warm = th.randn(1, obs_dim), th.zeros(1, model.horizon, action_dim)
    results: dict[str, Any] = {"plan": kernel_breakdown(lambda: model.policy.act(obs, warm), calls)}
    _fill(model.replay_buffer, 600)
    model.policy.set_training_mode(True)
    results["update"] = kernel_breakdown(lambda: model._update(model.batch_size), calls)
    results["learn"] = learn_breakdown(env_id, steps)
    return results


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_tdmpc_pc2.benchmarks.profile_small", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--env", default="cartpole-swingup", help="env of the learn profile")
    parser.add_argument("--dims", default="5x1", help="OBSxACT of the plan and update profiles")
    parser.add_argument("--steps", type=int, default=1000, help="profiled learn steps")
    parser.add_argument("--calls", type=int, default=100, help="profiled plan and update calls")
    args = parser.parse_args(argv)
    results = profile(args.env, args.dims, args.steps, args.calls)
    for part, figures in results.items():
        print(part)
        for key, value in figures.items():
            print(f"  {key:45s} {value:8.3f}")
    results = {**provenance(command_line("sb3_tdmpc_pc2.benchmarks.profile_small", argv)), **results}
    print(json.dumps(results))
    return results


def cli() -> None:
    """The console script (``tdmpcpc2-profile-small``): :func:`main`, its return value dropped (a script exits 0)."""
    main()


if __name__ == "__main__":
    cli()
