"""A tiny TDMPCPC2 learns a tiny task."""

import pytest
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_tdmpc_pc2 import TDMPCPC2


@pytest.mark.slow
def test_tiny_tdmpcpc2_swings_up_pendulum_within_5k_steps():
    # Random actions score about -1200 on Pendulum-v1; a swing-up policy scores about -150.
    model = TDMPCPC2("Pendulum-v1", preset="cpu-demo", seed=0)  # the README demo's configuration
    model.learn(5000)
    mean_return, _ = evaluate_policy(model, model.get_env(), n_eval_episodes=5)
    assert mean_return > -400
