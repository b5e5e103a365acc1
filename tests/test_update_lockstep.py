"""The reference agent's updates and ours on the same replay data (``sb3_tdmpc_pc2.experiments.update_lockstep``).

The run needs a checkout of ``DarthUtopian/tdmpc_square_public`` (``SB3_TDMPC_PC2_REFERENCE``) and is skipped
without it, saying so.
"""

import pickle
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch as th
from gymnasium import spaces

from sb3_tdmpc_pc2 import TDMPCPC2
from sb3_tdmpc_pc2.buffer import PlannerReplayBuffer
from sb3_tdmpc_pc2.experiments import update_lockstep


def _saved_buffer(path: Path, obs_dim: int, action_dim: int) -> Path:
    obs_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    buffer = PlannerReplayBuffer(2000, obs_space, spaces.Box(-1, 1, (action_dim,), np.float32), "cpu", horizon=3)
    rng = np.random.default_rng(0)
    for step in range(600):
        action = rng.uniform(-1, 1, (1, action_dim))
        done = np.array([step % 300 == 299])
        buffer.add(
            rng.normal(size=(1, obs_dim)),
            rng.normal(size=(1, obs_dim)),
            action,
            rng.uniform(size=1),
            done,
            [{"TimeLimit.truncated": bool(done[0])}],
            plan_mean=action,
            plan_std=np.full((1, action_dim), 0.4),
        )
    path.write_bytes(pickle.dumps(buffer))
    return path


TINY = dict(policy_kwargs=dict(latent_dim=16, mlp_dim=16, enc_dim=16, num_q=2, compile=False))


def test_bad_arguments_are_refused(tmp_path):
    with pytest.raises(ValueError, match="--actor-mode 'awac'"):
        update_lockstep.run(tmp_path, tmp_path / "buffer.pkl", "awac", 10, tmp_path / "out.csv")
    with pytest.raises(ValueError, match="--q-dropout 'sometimes'"):
        update_lockstep.run(tmp_path, tmp_path / "buffer.pkl", "sac", 10, tmp_path / "out.csv", q_dropout="sometimes")


def test_shared_noise_gives_every_agent_the_same_kth_draw_of_a_size():
    noise = update_lockstep.SharedNoise(seed=3, dropout=0.25)
    x, y = th.zeros(4, 5), th.zeros(20)
    noise.begin(7)
    first = [noise.randn_like(x), noise.randn_like(x), noise.randn_like(y), noise.keep_multiplier(1000, th.float64)]
    noise.begin(7)  # the second agent's update: the same draws in the same order
    second = [noise.randn_like(x), noise.randn_like(x), noise.randn_like(y), noise.keep_multiplier(1000, th.float64)]
    for a, b in zip(first, second, strict=True):
        assert th.equal(a, b)
    assert not th.equal(first[0], first[1])  # the k-th draw of a size differs from the (k+1)-th
    assert not th.equal(first[0].flatten(), first[2])  # and draws of other sizes have streams of their own
    noise.begin(8)
    assert not th.equal(noise.randn_like(x), first[0])
    mask = first[3]
    assert set(mask.unique().tolist()) == {0.0, 1 / 0.75} and 0.18 < float((mask == 0).float().mean()) < 0.32
    with noise.probe():  # fixed draws across updates, no dropout
        probe = noise.randn_like(x)
        assert th.equal(noise.keep_multiplier(10, th.float32), th.ones(10))
    noise.begin(9)
    with noise.probe():
        assert th.equal(noise.randn_like(x), probe)


def test_a_fresh_models_target_q_ensemble_is_out_of_training_mode():
    # The target heads never drop; before this, a fresh policy's first set_training_mode(True) returned early
    # and left them in training mode until the first set_training_mode(False).
    model = TDMPCPC2("TDMPCPolicy", "envs:cartpole-swingup", **TINY)
    world_model = model.policy.world_model
    assert not world_model.target_q_ensemble.training
    model.policy.set_training_mode(True)
    assert world_model.q_ensemble.training and not world_model.target_q_ensemble.training


def test_from_the_same_weights_and_noise_the_first_updates_agree(tmp_path, reference_checkout):
    buffer = _saved_buffer(tmp_path / "buffer.pkl", 5, 1)  # cartpole-swingup's shapes
    rows = update_lockstep.run(
        reference_checkout, buffer, "residual", 5, tmp_path / "out.csv", env="cartpole-swingup", every=1, band=True
    )
    assert len(rows) == 5
    for row in rows:
        assert row["reference_our_param_diff"] < 1e-5
        for quantity in ("q_scale", "q_mean", "pi_log_prob", "pi_std"):
            ours = row[f"our_{quantity}"]
            assert abs(row[f"reference_{quantity}"] - ours) <= 1e-4 * (1 + abs(ours))
    # the band (ours on another batch stream) moves away at once: the data, not the code, set it
    assert rows[-1]["our_band_param_diff"] > 100 * rows[-1]["reference_our_param_diff"]


@pytest.mark.parametrize("actor_mode", ["sac", "residual"])
def test_with_the_reference_s_always_on_dropout_our_q_dropout_always_updates_as_the_reference(
    tmp_path, reference_checkout, actor_mode
):
    # The reference's TD targets, target heads and pi loss all drop Q units; ours do with q_dropout="always",
    # given the same masks (the shared noise stream), and the two stay together.
    buffer = _saved_buffer(tmp_path / "buffer.pkl", 5, 1)  # cartpole-swingup's shapes
    rows = {
        mode: update_lockstep.run(
            reference_checkout,
            buffer,
            actor_mode,
            5,
            tmp_path / f"{mode}.csv",
            env="cartpole-swingup",
            every=1,
            q_dropout=mode,
        )
        for mode in ("always", "train")
    }
    for row in rows["always"]:
        assert row["reference_our_param_diff"] < 1e-5
        for quantity in ("q_scale", "q_mean", "pi_log_prob", "pi_std"):
            ours = row[f"our_{quantity}"]
            assert abs(row[f"reference_{quantity}"] - ours) <= 1e-4 * (1 + abs(ours))
    # and the mode matters: without the always-on dropout the same updates end elsewhere, ten times further from
    # the reference's than ours with it (a no-op option would leave ours at the train run's values)
    for quantity in ("q_mean", "q_std"):
        codes_apart = abs(rows["always"][-1][f"reference_{quantity}"] - rows["always"][-1][f"our_{quantity}"])
        modes_apart = abs(rows["always"][-1][f"our_{quantity}"] - rows["train"][-1][f"our_{quantity}"])
        assert modes_apart > 10 * codes_apart


def test_both_agents_update_on_the_same_windows(tmp_path, reference_checkout):
    buffer = _saved_buffer(tmp_path / "buffer.pkl", 5, 1)  # cartpole-swingup's shapes
    rows = update_lockstep.run(
        reference_checkout,
        buffer,
        "residual",
        20,
        tmp_path / "out.csv",
        env="cartpole-swingup",
        every=10,
    )
    table = pd.read_csv(tmp_path / "out.csv")
    assert list(table.columns) == list(update_lockstep.COLUMNS) and table["updates"].tolist() == [1, 10, 20]
    assert len(rows) == 3
    for row in rows:  # without --band its columns are empty
        assert all(np.isfinite(value) == ("band" not in key) for key, value in row.items())
    # both start from zero-initialised Q output layers and learn from the same rewards: Q moves off 0 alike
    assert rows[-1]["reference_q_mean"] > 0 and rows[-1]["our_q_mean"] > 0


def test_the_summary_says_where_the_two_codes_part(tmp_path):
    updates = np.arange(1, 11) * 100
    columns: dict[str, object] = {"updates": updates}
    for quantity in update_lockstep.QUANTITIES:
        columns[f"our_{quantity}"] = np.ones(10)
        columns[f"band_{quantity}"] = np.full(10, 2.0)  # the band: 1.0 apart
        columns[f"reference_{quantity}"] = np.ones(10)
    columns["reference_q_mean"] = np.where(updates >= 700, 1.5, 1.01)  # apart by 0.5 from 700 updates on
    columns["reference_our_param_diff"] = np.full(10, 1e-6)
    columns["our_band_param_diff"] = np.full(10, 0.5)
    table = pd.DataFrame(columns)[list(update_lockstep.COLUMNS)]
    table.to_csv(tmp_path / "run.csv", index=False)
    summary = update_lockstep.tracking_summary(tmp_path / "run.csv")
    rows = {line.split(" | ")[0].strip("| "): line for line in summary.splitlines() if line.startswith("| ")}
    assert "| 700 updates | 4 of 10 |" in rows["q_mean"] and "| 0.5 |" in rows["q_mean"]
    assert "not parted" in rows["q_scale"] and "not parted" in rows["parameters (max abs)"]
    table.assign(band_q_mean=np.nan).to_csv(tmp_path / "no_band.csv", index=False)
    with pytest.raises(ValueError, match="--band"):
        update_lockstep.tracking_summary(tmp_path / "no_band.csv")
