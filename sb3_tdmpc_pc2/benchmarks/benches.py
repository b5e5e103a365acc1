"""The measurements of the benchmark, each a function that returns its figures.

:func:`bench_config` times the plan and the update of one (size, dims) configuration against their compute
limits; :func:`bench_learn` measures ``learn`` env steps/s against the plan and update calls of the same steps
(``_StepClock``); :func:`bench_cpu_small` times the cpu_small configuration (``zoo_configs/cpu_small``) at one
thread, eager and compiled, beside the reference agent of :mod:`sb3_tdmpc_pc2.benchmarks.reference_agent`, with
its ``learn`` figure.
"""

from __future__ import annotations

import functools
import pathlib
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any, cast

import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_tdmpc_pc2.algorithm import TDMPCPC2
from sb3_tdmpc_pc2.benchmarks.flops import NetworkShapes, plan_flops, plan_matmuls, update_flops, update_matmuls
from sb3_tdmpc_pc2.benchmarks.machine import torch_threads
from sb3_tdmpc_pc2.benchmarks.probes import LayerShapeProbe, MatmulProbe
from sb3_tdmpc_pc2.benchmarks.synthetic import _build, _fill
from sb3_tdmpc_pc2.benchmarks.timing import Timing, _sync, _time_once, time_steady, time_with_probe
from sb3_tdmpc_pc2.policy import TDMPCPolicy

LEARN_ENV = "cartpole-swingup"
#: name of the CPU configuration of ``zoo_configs/cpu_small`` in ``--compile-time`` specs and results
CPU_SMALL = "cpu_small"
#: the envs whose ``learn`` steps/s the cpu_small rows report, by their (obs, action) dims
CPU_SMALL_LEARN_ENVS = {(5, 1): "cartpole-swingup", (151, 61): "h1hand-walk"}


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
