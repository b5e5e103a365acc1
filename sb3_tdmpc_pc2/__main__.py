"""``python -m sb3_tdmpc_pc2``: a short TD-M(PC)^2 training run on one env, then an evaluation.

Example: ``python -m sb3_tdmpc_pc2 --env Pendulum-v1 --timesteps 5000 --tiny`` (the ``cpu-demo`` preset: a
tiny model and planner that swing the pendulum up in about a minute on a CPU; without it the paper's
settings are used, at ``--model-size``). For full experiments use the rl-zoo3 front end,
``python -m sb3_tdmpc_pc2.zoo``.
"""

from __future__ import annotations

import argparse
from typing import Any

from stable_baselines3.common.evaluation import evaluate_policy

from sb3_tdmpc_pc2 import TDMPC2, TDMPCPC2
from sb3_tdmpc_pc2.presets import PRESETS, choose_threads


def main(argv: list[str] | None = None) -> float:
    parser = argparse.ArgumentParser(prog="python -m sb3_tdmpc_pc2", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--env", default="Pendulum-v1", help="Gymnasium ID, e.g. Pendulum-v1, cartpole-swingup, h1hand-run"
    )
    parser.add_argument("--algo", choices=["tdmpcpc2", "tdmpc2"], default="tdmpcpc2")
    parser.add_argument("--timesteps", type=int, default=3000)
    parser.add_argument(
        "--model-size",
        type=int,
        default=None,
        choices=[1, 5, 19, 48, 317],
        help="world-model size (default: 1, or the preset's)",
    )
    parser.add_argument(
        "--preset", choices=sorted(PRESETS), default=None, help="a named configuration (see presets.py)"
    )
    parser.add_argument("--tiny", action="store_true", help="the 'cpu-demo' preset: a tiny model and planner")
    parser.add_argument("--learning-starts", type=int, default=None, help="seed steps (default max(1000, 5 L))")
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch threads (default: the model's num_threads='auto': 1 for a preset or --model-size 1, else torch's)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--eval-episodes", type=int, default=3)
    parser.add_argument("--save", default=None, help="save the trained model to this path")
    parser.add_argument("--no-progress-bar", action="store_true")
    args = parser.parse_args(argv)

    preset = "cpu-demo" if args.tiny else args.preset
    kwargs: dict[str, Any] = {}  # the algorithm's keywords besides those given below
    if args.model_size is not None or preset is None:
        kwargs["model_size"] = args.model_size or 1
    if args.threads is not None:
        choose_threads(args.threads)  # else learn and predict follow num_threads="auto" (presets.torch_threads)
    algo = TDMPCPC2 if args.algo == "tdmpcpc2" else TDMPC2
    model = algo(
        args.env,
        preset=preset,
        learning_starts=args.learning_starts,
        seed=args.seed,
        device=args.device,
        verbose=1,
        **kwargs,
    )
    model.learn(args.timesteps, progress_bar=not args.no_progress_bar)
    env = model.get_env()
    assert env is not None  # the env it was made with
    mean_reward, std_reward = evaluate_policy(model, env, n_eval_episodes=args.eval_episodes)
    print(
        f"{args.algo} on {args.env} after {model.num_timesteps} steps: "
        f"mean return {mean_reward:.1f} +/- {std_reward:.1f}"
    )
    if args.save:
        model.save(args.save)
        print(f"saved to {args.save}")
    return mean_reward  # type: ignore[return-value]  # a float: no return_episode_rewards


def cli() -> None:
    """The console script (``tdmpcpc2-train``): :func:`main`, its return value dropped (a script exits 0)."""
    main()


if __name__ == "__main__":
    cli()
