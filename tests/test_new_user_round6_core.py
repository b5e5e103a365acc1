"""Issue 44, the newcomer's sixth round, the core items: predict on no rows, checkpoints that hold every
transition, a model that goes on alone after its pack, vmap's lerp warning, a packed seed's own draws."""

import json
import pickle
import warnings

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from torch.func import functional_call, vmap

from sb3_tdmpc_pc2 import TDMPCPC2, PlannerReplayBuffer
from sb3_tdmpc_pc2.evaluation import protocol
from sb3_tdmpc_pc2.lockstep import Lockstep
from sb3_tdmpc_pc2.math import RunningScale, quantiles
from sb3_tdmpc_pc2.packing import PackingError, SeedPack

TINY = dict(
    batch_size=16,
    horizon=3,
    num_samples=32,
    num_elites=4,
    num_pi_trajs=2,
    iterations=2,
    learning_starts=50,
    policy_kwargs=dict(latent_dim=16, mlp_dim=32, enc_dim=32, num_q=2, compile=False),
)


def model_tensors(model) -> dict[str, th.Tensor]:
    """The policy's parameters and buffers and both optimisers' state, by name (the tensors themselves)."""
    tensors = dict(model.policy.state_dict(keep_vars=True))
    for name in ("model_optimizer", "pi_optimizer"):
        optimizer = getattr(model.policy, name)
        for index, param in enumerate(p for group in optimizer.param_groups for p in group["params"]):
            for key, value in optimizer.state[param].items():
                tensors[f"{name}.{index}.{key}"] = value
    return tensors


# -------------------------------------------------------------------- 2: predict on no rows
@pytest.mark.parametrize("evaluation", ["fixed", "paper"])
@pytest.mark.parametrize("deterministic", [False, True])
def test_predict_on_no_rows_returns_empty_actions_and_warm_starts_as_sac_does(deterministic, evaluation):
    model = TDMPCPC2("Pendulum-v1", seed=0, **TINY)
    empty = np.zeros((0, 3), dtype=np.float32)
    with protocol(model, evaluation):
        actions, state = model.predict(empty, deterministic=deterministic)
        again, state_again = model.predict(empty, state=state, episode_start=np.zeros(0, bool))
    for value in (actions, again):
        assert value.shape == (0, 1) and value.dtype == np.float32  # SAC's: an empty (0, action_dim) array
    assert state.shape == state_again.shape == (0, 3, 1)  # an empty warm start, (0, horizon, action_dim)
    decision = model.policy.act(th.zeros(0, 3), use_planner=False)
    assert [tuple(field.shape) for field in decision] == [(0, 1), (0, 1), (0, 1), (0, 3, 1)]


