"""compare's logged training metrics as one table (``sb3_tdmpc_pc2.experiments.training_log``)."""

import pandas as pd
import pytest

from sb3_tdmpc_pc2.experiments import training_log

LOG = """\
Using cpu device
------------------------------------
| rollout/              |          |
|    ep_len_mean        | 500      |
| time/                 |          |
|    episodes           | 1        |
|    total_timesteps    | 500      |
------------------------------------
Pretraining: 2500 updates
------------------------------------
| eval/                 |          |
|    mean_reward_pi     | 20.1     |
| time/                 |          |
|    total_timesteps    | 2500     |
------------------------------------
------------------------------------
| rollout/              |          |
|    plan_std           | 0.348    |
| time/                 |          |
|    total_timesteps    | 3000     |
| train/                |          |
|    pi_log_prob        | 345      |
|    prior_active       | 1        |
|    q_scale            | 24.1     |
------------------------------------
"""


def test_each_dump_is_a_row_with_the_chosen_metrics(tmp_path):
    run = tmp_path / "runs" / "tdmpcpc2_s10" / "seed_2"
    run.mkdir(parents=True)
    (run / "stdout.log").write_text(LOG)
    out = tmp_path / "training.csv"
    training_log.main(["--runs", str(tmp_path), "--out", str(out), "--figure", str(tmp_path / "training.png")])
    assert (tmp_path / "training.png").stat().st_size > 0
    table = pd.read_csv(out)
    assert list(table.columns) == ["algo", "seed", "timesteps", *training_log.DEFAULT_KEYS]
    assert table["timesteps"].tolist() == [3000]  # the random phase's dump and the evaluation's hold none of the keys
    assert set(table["algo"]) == {"tdmpcpc2_s10"} and set(table["seed"]) == {2}
    row = table.iloc[0]
    assert (row["train/q_scale"], row["train/prior_active"], row["train/pi_log_prob"]) == (24.1, 1.0, 345.0)
    assert row["rollout/plan_std"] == pytest.approx(0.348)


def test_no_log_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="no runs/NAME/seed_S/stdout.log"):
        training_log.collect([tmp_path])
