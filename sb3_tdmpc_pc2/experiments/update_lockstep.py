"""The reference agent's updates and ours on the same replay data, side by side over thousands of updates.

``python -m sb3_tdmpc_pc2.experiments.update_lockstep --reference-path DIR --buffer RUN/checkpoint/replay_buffer_N.pkl
--actor-mode sac --updates 3000 --out lockstep.csv`` loads a replay buffer that one of ``compare``'s runs saved
(real transitions with the planner's stored mean and std), builds the reference's agent (a checkout of
``DarthUtopian/tdmpc_square_public`` given by path) and our model at the same small configuration, each from its
own random initialisation, and updates both on windows drawn by the same sampler from that buffer. Every
``--every`` updates it writes a row: the running Q scales ``S_q`` and the mean and spread of Q(h(s), π(h(s))) over a
fixed set of 256 probe states, for both.

Equal single updates on identical inputs are tested against recorded values (``tests/test_equivalence.py``);
this measures whether the two codes also *learn* alike from the same data over many updates, with their own
random draws (dropout, π's noise, the Q heads' choice) — what a whole-run difference between the two training
loops would otherwise leave open.
"""

from __future__ import annotations

import argparse
import csv
import io
import os
import pickle
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_tdmpc_pc2.atomic import write_atomically

COLUMNS = (
    "updates",
    "reference_q_scale",
    "our_q_scale",
    "reference_q_mean",
    "our_q_mean",
    "reference_q_std",
    "our_q_std",
)


class _SameWindows:
    """The reference buffer's ``sample()`` over our buffer: (obs, action, mu, std, reward, task), time-major."""

    def __init__(self, buffer: Any, batch_size: int) -> None:
        self.buffer, self.batch_size = buffer, batch_size

    def sample(self) -> tuple[Any, ...]:
        data = self.buffer.sample(self.batch_size)
        return data.observations, data.actions, data.plan_mean, data.plan_std, data.rewards, None


def run(
    reference_path: Path,
    buffer_path: Path,
    actor_mode: str,
    updates: int,
    out: Path,
    env: str = "quadruped-walk",
    every: int = 250,
    seed: int = 0,
    conf_dir: Path = Path("zoo_configs/cpu_small"),
) -> list[dict[str, float]]:
    """Update both agents ``updates`` times on ``buffer_path``'s data; write and return the rows.

    :raises ValueError: for an unknown ``actor_mode`` or a buffer of another env's shapes
    """
    import gymnasium as gym
    import torch as th

    import envs  # noqa: F401  (registers the DMControl IDs)
    from sb3_tdmpc_pc2 import TDMPC2, TDMPCPC2
    from sb3_tdmpc_pc2.benchmarks.reference_agent import ReferenceAgent, find_reference_package
    from sb3_tdmpc_pc2.experiments.reference_loop import small_settings
    from sb3_tdmpc_pc2.math import episode_discount, two_hot_inv
    from sb3_tdmpc_pc2.saving import restore_replay_buffer

    if actor_mode not in ("sac", "residual"):
        raise ValueError(f"--actor-mode {actor_mode!r}: choose sac (TD-MPC2) or residual (TD-M(PC)^2).")
    root = str(find_reference_package(Path(reference_path)))
    if root not in sys.path:
        sys.path.insert(0, root)
    with open(buffer_path, "rb") as file:
        buffer = pickle.load(file)  # noqa: S301 -- a buffer this project's compare wrote
    restore_replay_buffer(buffer)
    gym_env = gym.make(env)
    obs_shape, action_shape = gym_env.observation_space.shape, gym_env.action_space.shape
    assert obs_shape is not None and action_shape is not None  # Box spaces (DMControl)
    obs_dim, action_dim = obs_shape[0], action_shape[0]
    if buffer.observations.shape[-1] != obs_dim or buffer.actions.shape[-1] != action_dim:
        raise ValueError(f"{buffer_path} holds {buffer.observations.shape[-1]}-D observations, {env} has {obs_dim}.")
    settings = small_settings(conf_dir, env)
    settings.setdefault("num_enc_layers", 2)
    batch_size = int(settings["batch_size"])
    episode_length = int(getattr(gym_env.unwrapped, "episode_length", 1000))
    reference = ReferenceAgent(Path(reference_path), obs_dim, action_dim, settings, seed=seed)
    agent = reference.agent
    agent.cfg.actor_mode = actor_mode
    agent.cfg.episode_length = episode_length
    agent.discount = agent._get_discount(episode_length)
    algorithm = TDMPCPC2 if actor_mode == "residual" else TDMPC2
    model = algorithm(
        "TDMPCPolicy",
        gym_env,
        seed=seed,
        batch_size=batch_size,
        horizon=settings["horizon"],
        num_samples=settings["num_samples"],
        num_elites=settings["num_elites"],
        num_pi_trajs=settings["num_pi_trajs"],
        iterations=settings["iterations"],
        discount=episode_discount(episode_length),
        learning_starts=0,
        buffer_size=batch_size + buffer.horizon,
        policy_kwargs=dict(
            latent_dim=settings["latent_dim"],
            mlp_dim=settings["mlp_dim"],
            enc_dim=settings["enc_dim"],
            num_q=settings["num_q"],
            compile=False,
        ),
    )
    model.replay_buffer = buffer
    state = np.random.get_state()
    np.random.seed(seed + 10_000)
    probe = buffer.sample(256).observations[0]
    np.random.set_state(state)
    windows = _SameWindows(buffer, batch_size)
    world_model = model.policy.world_model
    rows: list[dict[str, float]] = []
    for done in range(1, updates + 1):
        agent.update(windows)
        model.policy.set_training_mode(True)
        model._update(batch_size)
        model.policy.set_training_mode(False)
        if done % every == 0 or done == updates:
            with th.no_grad():
                z = agent.model.encode(probe, None)
                q_reference = agent.model.Q(z, agent.model.pi(z, None)[1], None, return_type="avg")
                latent = world_model.encode(probe)
                q_ours = two_hot_inv(world_model.q_logits(latent, world_model.policy(latent).action), world_model.bins)
                q_ours = q_ours.mean(0)
            row = {
                "updates": float(done),
                "reference_q_scale": float(agent.scale.value),
                "our_q_scale": float(model.policy.scale.value),
                "reference_q_mean": float(q_reference.mean()),
                "our_q_mean": float(q_ours.mean()),
                "reference_q_std": float(q_reference.std()),
                "our_q_std": float(q_ours.std()),
            }
            rows.append(row)
            print(", ".join(f"{key} {value:.3g}" for key, value in row.items()), flush=True)
    text = io.StringIO()
    writer = csv.DictWriter(text, COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows({**row, "updates": int(row["updates"])} for row in rows)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(out, lambda file: file.write(text.getvalue().encode()))
    return rows


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_tdmpc_pc2.experiments.update_lockstep",
        description="The reference agent's updates and ours on the same saved replay data, each from its own "
        "initialisation: S_q and Q over the updates, as CSV.",
    )
    parser.add_argument("--reference-path", type=Path, required=True, help="a checkout of tdmpc_square_public")
    parser.add_argument("--buffer", type=Path, required=True, help="a replay_buffer_N.pkl of a compare run")
    parser.add_argument("--env", default="quadruped-walk", help="the buffer's task (default quadruped-walk)")
    parser.add_argument("--actor-mode", choices=("sac", "residual"), default="sac")
    parser.add_argument("--updates", type=int, default=3000)
    parser.add_argument("--every", type=int, default=250)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--conf-dir", type=Path, default=Path("zoo_configs/cpu_small"))
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--out", type=Path, required=True, help="the CSV file to write")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    from sb3_tdmpc_pc2.presets import choose_threads

    choose_threads(args.threads)
    run(
        args.reference_path,
        args.buffer,
        args.actor_mode,
        args.updates,
        args.out,
        args.env,
        args.every,
        args.seed,
        args.conf_dir,
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
