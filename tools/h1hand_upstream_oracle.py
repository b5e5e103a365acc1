"""Upstream HumanoidBench's side of :mod:`tools.measure_h1hand_divergence`: its ``h1hand-<task>-v0`` from
``reset(seed=s)`` under the measured action sequences.

It imports nothing from this project (only numpy, mujoco and gymnasium), so it also runs in a separate
virtualenv with upstream's own pinned requirements, as a script::

    python3 -m venv UPSTREAM_VENV
    UPSTREAM_VENV/bin/pip install mujoco==3.1.6 gymnasium==0.29.1 dm_control==1.0.20 imageio==2.34.2 "numpy<2"
    UPSTREAM_VENV/bin/python tools/h1hand_upstream_oracle.py --upstream-path DIR REQUEST.json RESULT.npz

``REQUEST.json`` holds ``{"task": ..., "seeds": [...], "keyframe": [61 actions], "chaos": bool, "steps": int}``,
``RESULT.npz`` the arrays of :func:`upstream_side`. :mod:`tools.measure_h1hand_divergence` writes the request and
reads the result (``--upstream-python``), or calls :func:`upstream_side` in its own process.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import sys
import types
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

MAX_STEPS = 1000  # the episode length
DIVERGENCE_STEP = 50
CHAOS = 1e-9  # the chaos floor's move of every qpos entry after the reset
POLICIES = ("zero", "keyframe hold", "random ±0.1", "random ±1")


def actions(policy: str, seed: int, keyframe: np.ndarray, steps: int = MAX_STEPS) -> np.ndarray:
    """The ``(steps, nu)`` float32 action sequence of ``policy`` for ``seed`` (the same on both sides; the random
    ones are the first rows of ``default_rng(seed).uniform(-a, a, (1000, nu))``)."""
    if policy == "zero":
        return np.zeros((steps, keyframe.size), np.float32)
    if policy == "keyframe hold":
        return np.tile(keyframe.astype(np.float32), (steps, 1))
    scale = float(policy.removeprefix("random ±"))
    return np.random.default_rng(seed).uniform(-scale, scale, (steps, keyframe.size)).astype(np.float32)


def rollout(env: Any, sequence: np.ndarray) -> tuple[int, np.ndarray]:
    """Step ``env`` (already reset) until it terminates and for at least :data:`DIVERGENCE_STEP` steps.

    Returns the termination step (0 if it did not terminate within the sequence) and ``qpos`` after
    :data:`DIVERGENCE_STEP` steps."""
    termination, qpos = 0, env.data.qpos.copy()
    for step, action in enumerate(sequence, start=1):
        terminated = env.step(action)[2]
        if step == DIVERGENCE_STEP:
            qpos = env.data.qpos.copy()
        if terminated and not termination:
            termination = step
        if termination and step >= DIVERGENCE_STEP:
            break
    return termination, qpos


def upstream_side(
    env: Any, seeds: list[int], keyframe: np.ndarray, chaos: bool, steps: int = MAX_STEPS
) -> dict[str, np.ndarray]:
    """Upstream's runs (``env`` is its unwrapped ``h1hand-<task>-v0``), as arrays over ``seeds``, each from
    ``reset(seed=s)`` with numpy's global generator seeded ``s`` first (upstream's sit_hard and reach draw from it):

    ``reset_qpos``/``reset_qvel`` (the state after ``reset(seed=s)``), ``zero_step_qpos`` (after one zero-action
    step from it) and, for the ``k``-th of :data:`POLICIES`, ``termination_k``, ``qpos50_k`` and (if ``chaos``)
    ``chaos_k``: the termination step with every ``qpos`` entry moved by :data:`CHAOS` after the reset."""
    out: dict[str, list[Any]] = {"reset_qpos": [], "reset_qvel": [], "zero_step_qpos": []}
    zero = np.zeros(env.model.nu, np.float32)
    for seed in seeds:
        _reset(env, seed)
        out["reset_qpos"].append(env.data.qpos.copy())
        out["reset_qvel"].append(env.data.qvel.copy())
        env.step(zero)
        out["zero_step_qpos"].append(env.data.qpos.copy())
    for k, policy in enumerate(POLICIES):
        for key in (f"termination_{k}", f"qpos50_{k}", f"chaos_{k}"):
            out[key] = []
        for seed in seeds:
            sequence = actions(policy, seed, keyframe, steps)
            _reset(env, seed)
            termination, qpos = rollout(env, sequence)
            out[f"termination_{k}"].append(termination)
            out[f"qpos50_{k}"].append(qpos)
            if chaos:
                _reset(env, seed)
                env.data.qpos[:] += CHAOS
                mujoco.mj_forward(env.model, env.data)
                out[f"chaos_{k}"].append(rollout(env, sequence)[0])
    return {key: np.array(values) for key, values in out.items()}


def _reset(env: Any, seed: int) -> None:
    np.random.seed(seed)  # noqa: NPY002  (upstream's own draws, for sit_hard and reach)
    env.reset(seed=seed)


def import_standalone(path: Path) -> None:
    """Import upstream's package from ``path`` in a process without this project.

    Upstream imports jax and flax (and torch, through ``humanoid_bench.mjx.flax_to_torch``) only for its
    hierarchical-policy wrappers: where they are not installed, empty stand-ins let the package import."""
    sys.path.insert(0, str(path))
    for package, submodule in (("jax", "jax.numpy"), ("flax", "flax.linen")):
        if package not in sys.modules and importlib.util.find_spec(package) is None:
            sys.modules[package], sys.modules[submodule] = types.ModuleType(package), types.ModuleType(submodule)
    if importlib.util.find_spec("torch") is None:
        stand_in = types.ModuleType("humanoid_bench.mjx.flax_to_torch")
        stand_in.TorchModel = stand_in.TorchPolicy = object  # type: ignore[attr-defined]
        sys.modules[stand_in.__name__] = stand_in
    importlib.import_module("humanoid_bench")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--upstream-path", type=Path, required=True, help="folder holding humanoid_bench")
    parser.add_argument("request", type=Path)
    parser.add_argument("result", type=Path)
    args = parser.parse_args()
    import_standalone(args.upstream_path)
    import gymnasium as gym

    request = json.loads(args.request.read_text())
    env = gym.make(f"h1hand-{request['task']}-v0", render_mode=None).unwrapped
    arrays = upstream_side(env, request["seeds"], np.asarray(request["keyframe"]), request["chaos"], request["steps"])
    arrays["mujoco_version"] = np.array(mujoco.__version__)
    np.savez(args.result, **arrays)  # type: ignore[arg-type]


if __name__ == "__main__":
    main()
