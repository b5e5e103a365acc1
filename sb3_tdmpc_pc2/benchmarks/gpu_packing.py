"""The prepared GPU check of packed seeds: the 5M model's plan and update latency, unpacked and packed, and a short
``learn`` on h1hand-run; about 8 minutes on one GPU.

``python -m sb3_tdmpc_pc2.benchmarks.gpu_packing --device cuda --out gpu_packing.json``

Measured (synchronising the device around each timed call, median of ``--repeats`` timed blocks of ``--calls``):
the plan (encode + MPPI, 512 samples, 6 iterations) and the update (batch 256) of one model of ``--model-size``
(default 5, the paper's) at h1hand-run's dimensions (151-D observations, 61-D actions) against a
:class:`~sb3_tdmpc_pc2.packing.SeedPack` of P = 1, 4, 16 such models (per call and per seed), then
``--learn-steps`` env steps of ``TDMPCPC2("h1hand-run")`` (the paper's settings) with their wall time. Eager by
default (``--compile`` to compile: longer). On a CPU-only machine ``--device cpu --model-size cpu`` runs the same
script at the CPU configuration (a smoke test of the script, not a GPU figure). The JSON records the commit, the
host's CPU model and cores, torch's version and the command beside the figures.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np


def _timed(fn: Callable[[], Any], device: Any, calls: int, repeats: int) -> float:
    """Median milliseconds per call of ``fn`` over ``repeats`` blocks of ``calls`` (after two warm-up calls)."""
    import torch as th

    def sync() -> None:
        if device.type == "cuda":
            th.cuda.synchronize(device)

    for _ in range(2):
        fn()
    sync()
    blocks = []
    for _ in range(repeats):
        began = time.perf_counter()
        for _ in range(calls):
            fn()
        sync()
        blocks.append((time.perf_counter() - began) / calls)
    return 1000 * float(np.median(blocks))


def _models(count: int, model_size: str, device: Any, compile: bool) -> list[Any]:
    from sb3_tdmpc_pc2 import TDMPCPC2
    from sb3_tdmpc_pc2.benchmarks.synthetic import SyntheticEnv, _fill

    keywords: dict[str, Any] = (
        {"preset": "cpu-demo"} if model_size == "cpu" else {"model_size": int(model_size), "batch_size": 256}
    )
    models = []
    for seed in range(count):
        model = TDMPCPC2(
            "TDMPCPolicy",
            SyntheticEnv(151, 61),
            seed=seed,
            device=device,
            buffer_size=5000,
            policy_kwargs={**keywords.pop("policy_kwargs", {}), "compile": compile},
            **keywords,
        )
        _fill(model.replay_buffer, 1200, seed)
        models.append(model)
    return models


def _packed_latency(
    size: int, model_size: str, device: Any, compile: bool, calls: int, repeats: int
) -> dict[str, float]:
    """The plan's and the update's milliseconds of a pack of ``size`` models, per call and per seed."""
    import torch as th

    from sb3_tdmpc_pc2.packing import SeedPack

    models = _models(size, model_size, device, compile)
    pack = SeedPack(models, compile=compile)
    horizon = models[0].horizon
    obs, warm = th.randn(size, 1, 151, device=device), th.zeros(size, 1, horizon, 61, device=device)
    keep = th.ones(size, 1, 1, 1, device=device)
    batches = [model.replay_buffer.sample(model.batch_size) for model in models]
    plan_ms = _timed(lambda: pack.plan(obs, warm, keep), device, calls, repeats)
    update_ms = _timed(lambda: pack.update(batches), device, calls, repeats)
    return {
        "plan_ms": plan_ms,
        "update_ms": update_ms,
        "plan_ms_per_seed": plan_ms / size,
        "update_ms_per_seed": update_ms / size,
    }


def run(
    device_name: str, model_size: str, packs: Sequence[int], learn_steps: int, calls: int, repeats: int, compile: bool
) -> dict[str, Any]:
    import torch as th

    from sb3_tdmpc_pc2 import TDMPCPC2

    device = th.device(device_name)
    result: dict[str, Any] = {
        "device": th.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "model_size": model_size,
        "compile": compile,
    }
    (single,) = _models(1, model_size, device, compile)
    obs = th.randn(1, 151, device=device)
    warm = th.zeros(1, single.horizon, 61, device=device)
    single.policy.set_training_mode(True)

    def update() -> None:
        single.policy.set_training_mode(True)
        single._update(single.batch_size)

    result["unpacked"] = {
        "plan_ms": _timed(lambda: single.policy.act(obs, warm), device, calls, repeats),
        "update_ms": _timed(update, device, calls, repeats),
    }
    for size in packs:
        result[f"packed_{size}"] = _packed_latency(size, model_size, device, compile, calls, repeats)
        print(json.dumps({f"packed_{size}": result[f"packed_{size}"]}), flush=True)
    if learn_steps > 0:
        model = TDMPCPC2("h1hand-run", device=device, learning_starts=learn_steps // 2, seed=0)
        began = time.perf_counter()
        model.learn(learn_steps)
        result["learn"] = {"env": "h1hand-run", "steps": learn_steps, "seconds": time.perf_counter() - began}
    return result


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_tdmpc_pc2.benchmarks.gpu_packing",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--model-size", default="5", help="a TD-MPC2 preset (1, 5, 19, ...) or 'cpu' (cpu-demo)")
    parser.add_argument("--packs", nargs="+", type=int, default=[1, 4, 16])
    parser.add_argument("--learn-steps", type=int, default=2000, help="env steps of the short learn (0: none)")
    parser.add_argument("--calls", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--compile", action="store_true")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    from sb3_tdmpc_pc2.benchmarks.machine import command_line, provenance

    result = run(args.device, args.model_size, args.packs, args.learn_steps, args.calls, args.repeats, args.compile)
    # the commit, the host's CPU, torch and the command ("device" names the GPU)
    result = {**provenance(command_line("sb3_tdmpc_pc2.benchmarks.gpu_packing", argv)), **result}
    print(json.dumps(result, indent=1))
    if args.out:
        with open(args.out, "w") as file:
            json.dump(result, file, indent=1)
    return result


if __name__ == "__main__":
    main()
