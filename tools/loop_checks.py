"""Two checks of where our training loop and the reference's could differ outside the agent (issue 28).

``python -m tools.loop_checks env --reference-path REF --task quadruped-walk --seed 1`` steps our DMControl env
(:mod:`envs.dmc`) and the reference's (its ``make_env``: dm-control, action repeat 2, ``action_scale``) from the
same seed with the same uniform random actions and prints how far their observations and rewards are apart:
at the reset, after the first step, and the step where the observations first differ by more than 1e-4.

``python -m tools.loop_checks eval-noise --model RUN/final_model.zip --episodes 16`` evaluates one saved model's
deterministic planner two ways on the same initial states: as ours does (the MPPI noise seeded afresh for each
call, :attr:`~sb3_tdmpc_pc2.policy.TDMPCPolicy.DETERMINISTIC_PLAN_SEED`) and as the reference's ``eval_mode``
does (fresh noise each call, the chosen elite's first action). It prints each episode's return and the means.

``python -m tools.loop_checks pi-states --model RUN/final_model.zip --evaluations 6`` evaluates π alone (5 episodes
per evaluation, as ``compare``) the way :class:`~sb3_tdmpc_pc2.callbacks.ValueBiasCallback` did before round 7,
reseeding its env at every evaluation (so every evaluation saw the same 5 initial states), and as it does now,
seeding only the first reset; it prints each evaluation's mean return both ways.

``python -m tools.loop_checks q-dropout --reference-path REF`` evaluates the reference agent's Q ensemble
(online and target heads) twice on the same inputs in eval mode, and ours likewise, and prints how far the two
evaluations are apart: the reference's differ, because its ``Ensemble`` runs a copy of the first head made at
construction, which ``train()``/``eval()`` never reach, so its dropout is on in every Q evaluation (TD targets,
target heads, planning); ours drop only in the online heads during training.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np


def env_check(reference_path: Path, task: str, seed: int, steps: int = 500) -> None:
    from omegaconf import OmegaConf

    from envs.dmc import make_dmc
    from sb3_tdmpc_pc2.benchmarks.reference_agent import find_reference_package
    from sb3_tdmpc_pc2.experiments import reference_loop

    sys.path.insert(0, str(find_reference_package(reference_path)))
    reference_loop._import_patched_reference()
    from tdmpc_square.envs.dmcontrol import make_env  # type: ignore[import-not-found]  # the reference checkout

    theirs = make_env(OmegaConf.create({"task": task, "obs": "state", "seed": seed, "multitask": False}))
    ours = make_dmc(task)
    first = np.abs(np.asarray(theirs.reset()[0]) - ours.reset(seed=seed)[0]).max()
    print(f"reset: observations {first:.3g} apart")
    rng = np.random.default_rng(0)
    for step in range(steps):
        action = rng.uniform(-1, 1, ours.action_space.shape).astype(np.float32)
        obs_theirs, reward_theirs, *_ = theirs.step(action)
        obs_ours, reward_ours, *_ = ours.step(action)
        gap = float(np.abs(np.asarray(obs_theirs) - obs_ours).max())
        if step == 0:
            print(f"step 1: observations {gap:.3g} apart, rewards {abs(float(reward_theirs) - float(reward_ours)):.3g}")
        if gap > 1e-4:
            print(f"step {step + 1}: observations first more than 1e-4 apart ({gap:.3g})")
            return
    print(f"observations within 1e-4 for {steps} steps")


def eval_noise(model_path: Path, episodes: int, task: str = "quadruped-walk") -> dict[str, list[float]]:
    import gymnasium as gym
    import torch as th

    import envs  # noqa: F401  (registers the DMControl IDs)
    from sb3_tdmpc_pc2 import TDMPCPC2

    model = TDMPCPC2.load(model_path, device="cpu")
    policy, env = model.policy, gym.make(task)

    def episode(seed: int, fixed: bool) -> float:
        obs, _ = env.reset(seed=seed)
        warm, start, total, done = None, True, 0.0, False
        while not done:
            decision = policy.act(th.as_tensor(obs).reshape(1, -1), warm, np.array([start]), deterministic=fixed)
            warm, start = decision.warm_start, False
            obs, reward, terminated, truncated, _ = env.step(decision.mean[0].numpy())
            total, done = total + float(reward), terminated or truncated
        return total

    returns = {mode: [episode(1000 + i, mode == "seeded") for i in range(episodes)] for mode in ("seeded", "fresh")}
    print(json.dumps({mode: [round(value, 1) for value in values] for mode, values in returns.items()}))
    print({mode: round(float(np.mean(values)), 1) for mode, values in returns.items()})
    return returns


def pi_states(model_path: Path, evaluations: int, task: str = "quadruped-walk", seed: int = 20_000) -> None:
    import gymnasium as gym
    import torch as th

    import envs  # noqa: F401  (registers the DMControl IDs)
    from sb3_tdmpc_pc2 import TDMPCPC2

    world_model = TDMPCPC2.load(model_path, device="cpu").policy.world_model
    world_model.train(False)

    def evaluation(env: gym.Env, reseed: bool, first: bool) -> float:
        returns = []
        for episode in range(5):
            obs, _ = env.reset(seed=seed if episode == 0 and (reseed or first) else None)
            total, done = 0.0, False
            while not done:
                with th.no_grad():
                    action = world_model.policy(world_model.encode(th.as_tensor(obs).reshape(1, -1))).mean_action
                obs, reward, terminated, truncated, _ = env.step(action[0].numpy())
                total, done = total + float(reward), terminated or truncated
            returns.append(total)
        return float(np.mean(returns))

    for reseed in (True, False):
        env = gym.make(task)
        means = [evaluation(env, reseed, i == 0) for i in range(evaluations)]
        label = "reseeded at every evaluation (before)" if reseed else "seeded once (now)"
        print(f"{label}: " + ", ".join(f"{value:.1f}" for value in means) + f"; mean {np.mean(means):.1f}")


def q_dropout(reference_path: Path, seed: int = 0) -> dict[str, float]:
    import torch as th

    from sb3_tdmpc_pc2.benchmarks.reference_agent import ReferenceAgent
    from sb3_tdmpc_pc2.world_model import ModelSize, WorldModel

    settings = dict(latent_dim=32, mlp_dim=64, enc_dim=64, num_enc_layers=2, num_q=2, batch_size=64, horizon=3)
    settings.update(iterations=3, num_samples=64, num_elites=8, num_pi_trajs=4)
    reference = ReferenceAgent(reference_path, 24, 4, settings, seed=seed).agent.model
    ours = WorldModel(24, 4, ModelSize(latent_dim=32, mlp_dim=64, enc_dim=64, num_enc_layers=2, num_q=2))
    generator = th.Generator().manual_seed(seed)
    z, action = th.randn(256, 32, generator=generator).softmax(-1), th.rand(256, 4, generator=generator) * 2 - 1
    gaps = {}
    with th.no_grad():
        # random weights (both start with zero output layers), so that dropout shows in the output
        parameters = [*reference._Qs.params, *reference._target_Qs.params]
        parameters += [*ours.q_ensemble.parameters(), *ours.target_q_ensemble.parameters()]
        for parameter in parameters:
            parameter.normal_(0.0, 0.3, generator=generator)
        reference.eval()
        ours.eval()
        za = th.cat([z, action], dim=-1)
        for name, evaluate in (
            ("reference online Q", lambda: reference._Qs(za)),
            ("reference target Q", lambda: reference._target_Qs(za)),
            ("our online Q", lambda: ours.q_logits(z, action)),
            ("our target Q", lambda: ours.q_logits(z, action, target=True)),
        ):
            gaps[name] = float((evaluate() - evaluate()).abs().max())
            print(f"{name}, eval mode: two evaluations of the same inputs {gaps[name]:.3g} apart")
    return gaps


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m tools.loop_checks", description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    env = commands.add_parser("env", help="our DMControl env against the reference's, same seed and actions")
    env.add_argument("--reference-path", type=Path, required=True)
    env.add_argument("--task", default="quadruped-walk")
    env.add_argument("--seed", type=int, default=1)
    noise = commands.add_parser("eval-noise", help="a model's deterministic planner, seeded noise against fresh")
    noise.add_argument("--model", type=Path, required=True)
    noise.add_argument("--episodes", type=int, default=16)
    noise.add_argument("--task", default="quadruped-walk")
    states = commands.add_parser("pi-states", help="pi's evaluation reseeded every time (before) and seeded once")
    states.add_argument("--model", type=Path, required=True)
    states.add_argument("--evaluations", type=int, default=6)
    states.add_argument("--task", default="quadruped-walk")
    dropout = commands.add_parser("q-dropout", help="whether the reference's and our Q heads drop in eval mode")
    dropout.add_argument("--reference-path", type=Path, required=True)
    args = parser.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    torch.set_num_threads(1)
    if args.command == "env":
        env_check(args.reference_path, args.task, args.seed)
    elif args.command == "q-dropout":
        q_dropout(args.reference_path)
    elif args.command == "pi-states":
        pi_states(args.model, args.evaluations, args.task)
    else:
        eval_noise(args.model, args.episodes, args.task)


if __name__ == "__main__":
    main()
