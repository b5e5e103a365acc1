"""Evaluation protocols: deterministic predict is a function of the observation; the paper's protocol draws fresh
noise; compare's runs record which one made their evaluations."""

import json
from dataclasses import asdict, replace

import numpy as np
import pytest
import torch as th
from test_packing import TINY  # the same tiny model

from sb3_tdmpc_pc2 import TDMPCPC2
from sb3_tdmpc_pc2.evaluation import protocol


@pytest.fixture(scope="module")
def model():
    return TDMPCPC2("TDMPCPolicy", "Pendulum-v1", seed=0, **TINY).learn(80)


def test_identical_observations_get_identical_deterministic_actions(model):
    obs = np.array([[0.3, -0.9, 1.5]] * 4, dtype=np.float32)
    actions, _ = model.predict(obs, deterministic=True)
    assert np.all(actions == actions[0])  # each row's own fixed draws, not the batch's
    alone, _ = model.predict(obs[:1], deterministic=True)
    np.testing.assert_array_equal(actions[:1], alone)  # the same action alone or in a batch
    mixed = np.array([[0.3, -0.9, 1.5], [-1.0, 0.1, 0.0], [0.3, -0.9, 1.5]], dtype=np.float32)
    actions, _ = model.predict(mixed, deterministic=True)
    np.testing.assert_array_equal(actions[0], actions[2])


def test_the_paper_protocol_draws_fresh_noise_while_deterministic_predict_repeats(model):
    obs = np.array([0.3, -0.9, 1.5], dtype=np.float32)
    first, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(first, model.predict(obs, deterministic=True)[0])
    th.manual_seed(0)
    with protocol(model, "paper"):
        fresh = [model.predict(obs, deterministic=True)[0] for _ in range(4)]
    assert len({float(action[0]) for action in fresh}) > 1  # two evaluations of one model differ
    np.testing.assert_array_equal(first, model.predict(obs, deterministic=True)[0])  # the block restored "fixed"
    assert model.policy.evaluation_protocol == "fixed"
    with pytest.raises(ValueError, match="Unknown evaluation protocol 'fresh'"):
        with protocol(model, "fresh"):
            pass


def test_a_run_made_before_the_protocol_was_recorded_is_not_extended_under_another(tmp_path):
    from sb3_tdmpc_pc2.experiments.run import RunSpec, plan_run

    spec = RunSpec("tdmpcpc2", "tdmpcpc2", "Pendulum-v1", 0, 300, str(tmp_path), "c.yml", {}, 150, 1, 150)
    stored = asdict(spec)
    del stored["eval_protocol"]  # a spec.json of an earlier round
    (tmp_path / "spec.json").write_text(json.dumps(stored))
    (tmp_path / "run.json").write_text(json.dumps({"attempts": [], "done": True, "steps": 300}))
    with pytest.raises(ValueError, match="eval_protocol: stored 'fixed', now 'paper'"):
        plan_run(replace(spec, timesteps=600))
    assert plan_run(replace(spec, timesteps=600, eval_protocol="fixed")) == "run"


def test_the_protocol_comparison_pairs_episodes_from_the_same_initial_states(model, tmp_path):
    pytest.importorskip("pandas")
    from sb3_tdmpc_pc2.experiments.protocols import main

    model.save(tmp_path / "tiny.zip")
    page = main(["--runs", f"{tmp_path / 'tiny.zip'}@Pendulum-v1", "--episodes", "2", "--out", str(tmp_path / "out")])
    import pandas as pd

    table = pd.read_csv(tmp_path / "out" / "episodes.csv")
    assert sorted(set(table["protocol"])) == ["fixed", "paper"] and len(table) == 4
    fixed = table[table["protocol"] == "fixed"]["return"].to_numpy()
    again = main(["--runs", f"{tmp_path / 'tiny.zip'}@Pendulum-v1", "--episodes", "2", "--out", str(tmp_path / "b")])
    refixed = pd.read_csv(tmp_path / "b" / "episodes.csv")
    np.testing.assert_allclose(fixed, refixed[refixed["protocol"] == "fixed"]["return"].to_numpy())  # same states
    assert page == again and "Mean over the 1 models" in page and (tmp_path / "out" / "results.md").exists()
