"""``tools.study_snapshot``: the combined evaluations.csv of grids still running (issue 45)."""

import json
from pathlib import Path

import pytest

from sb3_tdmpc_pc2.experiments.evaluations import read_evaluations
from tools.study_snapshot import snapshot


def _run(out: Path, algo: str, seed: int, steps: list[int], seconds: list[float], checkpoint: int) -> None:
    folder = out / "runs" / algo / f"seed_{seed}"
    folder.mkdir(parents=True)
    rows = [f"{step},{10 * seed + step / 1000},{step / 2000},1.5,1.0,50.0,paper" for step in steps]
    header = "timesteps,mean_reward,mean_reward_pi,q_estimate,mc_return,value_bias_pct,protocol"
    (folder / "evaluations.csv").write_text("\n".join([header, *rows]) + "\n")
    attempts = [{"start_step": 0, "end_step": checkpoint, "seconds": s, "node": "vm"} for s in seconds]
    info = {"attempts": attempts, "done": False, "steps": checkpoint, "timesteps_requested": 1000}
    (folder / "run.json").write_text(json.dumps(info))


def test_two_running_grids_become_one_table_of_their_shared_evaluations(tmp_path):
    _run(tmp_path / "a", "tdmpcpc2", 0, [25, 50], [100.0, 20.0], 50)
    _run(tmp_path / "a", "tdmpcpc2", 1, [25, 50, 75], [130.0], 75)  # one evaluation ahead of its pack mate
    _run(tmp_path / "b", "tdmpc2", 0, [25], [60.0], 25)
    _run(tmp_path / "b", "tdmpc2", 1, [25], [70.0], 25)
    lines = snapshot([tmp_path / "a", tmp_path / "b"], tmp_path / "out" / "evaluations.csv")
    assert lines[0] == (
        "tdmpcpc2 seed 0: evaluated to 50, checkpoint at 50 of 1000 steps, 2 attempt(s), 0.03 h to that checkpoint, "
        "done: False"
    )
    results = read_evaluations(tmp_path / "out" / "evaluations.csv", ["tdmpcpc2", "tdmpc2"], [0, 1], protocol="paper")
    assert results["tdmpcpc2"]["timesteps"].tolist() == [25, 50]  # the steps both seeds reached
    assert results["tdmpcpc2"]["mean_reward"][1].tolist() == [10.025, 10.05]
    assert results["tdmpcpc2"]["seconds"].tolist() == [120.0, 130.0]  # every attempt's time
    assert results["tdmpc2"]["timesteps"].tolist() == [25]
    assert results["tdmpc2"]["value_bias_pct"].tolist() == [[50.0], [50.0]]
    assert set(results["tdmpc2"]["protocol"]) == {"paper"}


def test_an_algo_in_two_folders_is_refused(tmp_path):
    _run(tmp_path / "a", "tdmpc2", 0, [25], [1.0], 25)
    _run(tmp_path / "b", "tdmpc2", 0, [25], [1.0], 25)
    with pytest.raises(ValueError, match="tdmpc2 is in more than one"):
        snapshot([tmp_path / "a", tmp_path / "b"], tmp_path / "evaluations.csv")
