"""``python -m sb3_tdmpc_pc2``: a short TD-M(PC)^2 training run on one env, then an evaluation.

Example: ``python -m sb3_tdmpc_pc2 --env Pendulum-v1 --timesteps 5000 --tiny`` (a tiny model and planner
that swings the pendulum up in about a minute on a CPU; without ``--tiny`` the paper's settings are used).
For full experiments use the rl-zoo3 front end, ``python -m sb3_tdmpc_pc2.zoo``.
"""

from __future__ import annotations

import argparse

import torch as th
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_tdmpc_pc2 import TDMPC2, TDMPCPC2


#: A configuration small enough to learn Pendulum-v1 in a minute or two on a CPU.
TINY = dict(
    batch_size=64,
    num_samples=64,
    num_elites=8,
    num_pi_trajs=4,
    iterations=3,
    pretrain_steps=300,
    policy_kwargs=dict(latent_dim=32, mlp_dim=64, enc_dim=64, num_q=2),
)


def main(argv: list[str] | None = None) -> float:
    parser = argparse.ArgumentParser(prog="python -m sb3_tdmpc_pc2", description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Pendulum-v1", help="Gymnasium ID, e.g. Pendulum-v1, cartpole-swingup, h1hand-run")
    parser.add_argument("--algo", choices=["tdmpcpc2", "tdmpc2"], default="tdmpcpc2")
    parser.add_argument("--timesteps", type=int, default=3000)
    parser.add_argument("--model-size", type=int, default=1, choices=[1, 5, 19, 48, 317])
    parser.add_argument("--learning-starts", type=int, default=None, help="seed steps (default max(1000, 5 L))")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--eval-episodes", type=int, default=3)
    parser.add_argument("--tiny", action="store_true", help="a tiny model and planner, for a quick CPU demo")
    parser.add_argument("--save", default=None, help="save the trained model to this path")
    parser.add_argument("--no-progress-bar", action="store_true")
    args = parser.parse_args(argv)

    algo = TDMPCPC2 if args.algo == "tdmpcpc2" else TDMPC2
    kwargs = TINY if args.tiny else {}
    if args.tiny:
        th.set_num_threads(1)  # tiny networks: one thread is faster than several
    model = algo(args.env, model_size=args.model_size, learning_starts=args.learning_starts, seed=args.seed,
                 device=args.device, verbose=1, **kwargs)
    model.learn(args.timesteps, progress_bar=not args.no_progress_bar)
    mean_reward, std_reward = evaluate_policy(model, model.get_env(), n_eval_episodes=args.eval_episodes)
    print(f"{args.algo} on {args.env} after {model.num_timesteps} steps: mean return {mean_reward:.1f} +/- {std_reward:.1f}")
    if args.save:
        model.save(args.save)
        print(f"saved to {args.save}")
    return mean_reward


if __name__ == "__main__":
    main()
