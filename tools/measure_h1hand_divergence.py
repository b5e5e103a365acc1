"""How far our H1-hand physics is from upstream HumanoidBench's on identical inputs (``h1hand-run``, or a task)::

    python -m tools.measure_h1hand_divergence --upstream-path DIR --chaos
    python -m tools.measure_h1hand_divergence --upstream-path DIR --chaos --upstream-python UPSTREAM_VENV/bin/python
    python -m tools.measure_h1hand_divergence --upstream-path DIR --task hurdle --steps 300

``DIR`` is a folder holding HumanoidBench's ``humanoid_bench`` package. Upstream is an oracle, never needed
otherwise. By default it runs in this process, on our MuJoCo (:func:`tools.benchmark_h1hand.import_upstream`),
so only the two models differ. With ``--upstream-python`` the reference runs are upstream's in that interpreter
(a virtualenv with upstream's pinned requirements: MuJoCo 3.1.6, gymnasium 0.29.1, dm_control 1.0.20, imageio),
through :mod:`tools.h1hand_upstream_oracle`, and upstream on our MuJoCo is measured against them too: what the
MuJoCo versions alone account for. The reference runs start from ``reset(seed=s)`` (numpy's global generator
seeded ``s`` too, for upstream's sit_hard and reach); the compared env from its own ``reset(seed=s)`` (the reset
gap printed is the largest difference of the two states, quaternions normalized), then given the reference's
exact ``qpos``/``qvel``. Printed, for seeds 0 .. ``--seeds`` − 1:

1. **One zero-action step** (every actuator at mid ctrlrange): per seed, the largest ``|Δq|`` against the
   reference over the 48 finger joints (``lh_*``, ``rh_*``) and over the 21 body joints (legs, torso, arms,
   wrists).
2. **Terminations**, one table row per action sequence (zero, keyframe hold, uniform random ±0.1 and ±1 drawn as
   ``np.random.default_rng(s).uniform(-a, a, (1000, 61)).astype(np.float32)``, the first ``--steps`` of them):
   the reference's termination step per seed (– : none within ``--steps``), the reference against itself with
   every ``qpos`` entry moved by +1e-9 after the reset (``--chaos``: the chaos floor), the compared env's, on how
   many seeds it ends within 5 steps of the reference (or neither ends), the means, and the body / hand
   divergence after 50 steps (largest ``|Δq|`` over each group's joints, mean over seeds).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

import envs  # noqa: F401  (registers the IDs)
from envs.h1hand import TASK_NAMES
from envs.h1hand.env import H1HandEnv
from tools.h1hand_upstream_oracle import DIVERGENCE_STEP, MAX_STEPS, POLICIES, actions, rollout, upstream_side

CLOSE_STEPS = 5
ORACLE = Path(__file__).with_name("h1hand_upstream_oracle.py")


def hinge_qpos_indices(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """``qpos`` indices of the robot's hand joints and of its other hinge joints (the free base left out)."""
    hand: list[int] = []
    body: list[int] = []
    for j in range(model.njnt):
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            continue
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
        (hand if name.startswith(("lh_", "rh_")) else body).append(int(model.jnt_qposadr[j]))
    return np.array(hand), np.array(body)


def upstream_here(path: Path, task: str) -> Any:
    """Upstream's unwrapped ``h1hand-<task>-v0`` in this process, on our MuJoCo."""
    from tools.benchmark_h1hand import import_upstream

    import_upstream(path)
    return gym.make(f"h1hand-{task}-v0", render_mode=None).unwrapped


def run_oracle(python: str, path: Path, request: dict[str, Any]) -> dict[str, np.ndarray]:
    """:func:`tools.h1hand_upstream_oracle.upstream_side` in the interpreter ``python``, on ``request``'s task,
    seeds, keyframe action, chaos flag and steps."""
    with tempfile.TemporaryDirectory() as scratch:
        request_file, result = Path(scratch, "request.json"), Path(scratch, "result.npz")
        request_file.write_text(json.dumps(request))
        command = [python, str(ORACLE), "--upstream-path", str(path), str(request_file), str(result)]
        subprocess.run(command, check=True, env={**os.environ, "PYTHONWARNINGS": "ignore"})
        with np.load(result) as arrays:
            return {key: arrays[key] for key in arrays.files}


def _normalized(model: mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
    """``qpos`` with the free joints' quaternions normalized (newer MuJoCo normalizes them in place)."""
    qpos = qpos.copy()
    for j in np.flatnonzero(model.jnt_type == mujoco.mjtJoint.mjJNT_FREE):
        adr = int(model.jnt_qposadr[j]) + 3
        qpos[adr : adr + 4] /= np.linalg.norm(qpos[adr : adr + 4])
    return qpos


def start_from(env: Any, seed: int, qpos: np.ndarray, qvel: np.ndarray) -> float:
    """``reset(seed=seed)``, then the reference's state; returns the largest difference of the reset from it
    (quaternions compared normalized)."""
    env.reset(seed=seed)
    model = env.model
    qpos_gap = np.abs(_normalized(model, env.data.qpos) - _normalized(model, qpos)).max()
    gap = float(max(qpos_gap, np.abs(env.data.qvel - qvel).max()))
    env.data.qpos[:], env.data.qvel[:] = qpos, qvel
    mujoco.mj_forward(model, env.data)
    return gap


def measure(
    env: Any, keyframe: np.ndarray, reference: dict[str, np.ndarray], seeds: list[int], steps: int = MAX_STEPS
) -> tuple[list[Any], dict[str, Any]]:
    """``env`` (ours, or upstream on our MuJoCo) against the reference upstream runs, on their states: the
    zero-step rows and, per policy, the termination comparison."""
    hand, body = hinge_qpos_indices(env.model)
    zero = np.zeros(env.model.nu, np.float32)
    zero_rows = []
    for i, seed in enumerate(seeds):
        gap = start_from(env, seed, reference["reset_qpos"][i], reference["reset_qvel"][i])
        env.step(zero)
        delta = np.abs(env.data.qpos - reference["zero_step_qpos"][i])
        zero_rows.append((seed, gap, float(delta[hand].max()), float(delta[body].max())))
    table: dict[str, Any] = {}
    for k, policy in enumerate(POLICIES):
        ends, body_div, hand_div = [], [], []
        for i, seed in enumerate(seeds):
            start_from(env, seed, reference["reset_qpos"][i], reference["reset_qvel"][i])
            termination, qpos = rollout(env, actions(policy, seed, keyframe, steps))
            delta = np.abs(qpos - reference[f"qpos50_{k}"][i])
            ends.append(termination)
            body_div.append(float(delta[body].max()))
            hand_div.append(float(delta[hand].max()))
        table[policy] = {
            "upstream": reference[f"termination_{k}"].tolist(),
            "chaos": reference[f"chaos_{k}"].tolist(),
            "ours": ends,
            "body": float(np.mean(body_div)),
            "hand": float(np.mean(hand_div)),
        }
    return zero_rows, table


def _list(values: list[int]) -> str:
    return " ".join(str(v) if v else "–" for v in values)  # –: did not terminate


def _steps(values: list[int], reference: list[int]) -> str:
    return "identical" if values == reference else _list(values)


def _close(values: list[int], reference: list[int]) -> int:
    """On how many seeds both end within :data:`CLOSE_STEPS` of each other, or neither ends."""
    return sum(a == b or (a and b and abs(a - b) <= CLOSE_STEPS) for a, b in zip(values, reference, strict=True))


def print_tables(label: str, zero_rows: list[Any], table: dict[str, Any], chaos: bool) -> None:
    """The two tables of the module docstring, for ``label`` (the env compared) against upstream."""
    print(f"\n{label}: one zero-action step from the same state, largest |dq| against upstream")
    print("| seed | reset gap | hand joints (rad) | body joints (rad) |\n|---|---|---|---|")
    for seed, gap, hand, body in zero_rows:
        print(f"| {seed} | {gap:.1e} | {hand:.2e} | {body:.2e} |")
    print(f"| max | | {max(r[2] for r in zero_rows):.2e} | {max(r[3] for r in zero_rows):.2e} |")
    print(f"\n{label}: termination steps, – none (divergence after 50 steps, mean over seeds)")
    print(
        f"| actions | upstream termination steps | upstream, qpos + 1e-9 | {label} | within 5 steps"
        " | means, upstream / this | body / hand divergence |\n|---|---|---|---|---|---|---|"
    )
    for policy, runs in table.items():
        reference = runs["upstream"]
        floor = _steps(runs["chaos"], reference) if chaos else "-"
        ends = [v for v in reference if v], [v for v in runs["ours"] if v]
        means = " / ".join(f"{np.mean(e):.1f}" if e else "–" for e in ends)
        print(
            f"| {policy} | {_list(reference)} | {floor} | {_steps(runs['ours'], reference)} "
            f"| {_close(runs['ours'], reference)} of {len(reference)} | {means} "
            f"| {runs['body']:.2g} / {runs['hand']:.2g} rad |"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--upstream-path", type=Path, required=True, help="folder holding humanoid_bench")
    parser.add_argument("--upstream-python", default=None, help="run upstream in this interpreter (its virtualenv)")
    parser.add_argument("--task", default="run", choices=TASK_NAMES)
    parser.add_argument("--seeds", type=int, default=10, help="seeds 0 .. N-1")
    parser.add_argument("--steps", type=int, default=MAX_STEPS, help="the longest rollout (at least 50)")
    parser.add_argument("--chaos", action="store_true", help="also run upstream with qpos moved by 1e-9")
    args = parser.parse_args()
    if args.steps < DIVERGENCE_STEP:
        parser.error(f"--steps must be at least {DIVERGENCE_STEP}")
    ours = gym.make(f"h1hand-{args.task}").unwrapped
    assert isinstance(ours, H1HandEnv)
    keyframe, seeds = ours.keyframe_action(), list(range(args.seeds))
    print(f"h1hand-{args.task}; load average at the start: {os.getloadavg()}", flush=True)
    upstream = upstream_here(args.upstream_path, args.task)
    if args.upstream_python is None:
        reference = upstream_side(upstream, seeds, keyframe, args.chaos, args.steps)
        reference["mujoco_version"] = np.array(mujoco.__version__)
    else:
        request = {"task": args.task, "seeds": seeds, "keyframe": keyframe.tolist(), "chaos": args.chaos}
        reference = run_oracle(args.upstream_python, args.upstream_path, {**request, "steps": args.steps})
    print(f"ours and upstream here: mujoco {mujoco.__version__}; the reference upstream: {reference['mujoco_version']}")
    print_tables("ours", *measure(ours, keyframe, reference, seeds, args.steps), args.chaos)
    if args.upstream_python is not None:  # how much the MuJoCo versions alone part the two upstream runs
        here = f"upstream on mujoco {mujoco.__version__}"
        print_tables(here, *measure(upstream, keyframe, reference, seeds, args.steps), args.chaos)
    print(f"\nload average at the end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
