"""compare's command line on bad or unusual input: the checks that refuse before anything runs (issue 31)."""

import pytest

pytest.importorskip("ray")
pytest.importorskip("rliable")

from sb3_tdmpc_pc2.experiments.compare import main  # noqa: E402


@pytest.mark.parametrize("seeds", ["0", "-2"])
def test_seeds_below_one_is_an_argparse_error(seeds, tmp_path, capsys):
    args = ["--env", "Pendulum-v1", "--algos", "sac", "--timesteps", "100", "--out", str(tmp_path / "out")]
    with pytest.raises(SystemExit) as exit_info:
        main([*args, "--seeds", seeds])
    assert exit_info.value.code == 2  # argparse's usage error, not a traceback from the aggregation
    assert f"--seeds: must be at least 1, got {seeds}" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    from sb3_tdmpc_pc2.experiments import aggregate

    with pytest.raises(SystemExit) as exit_info:
        aggregate.main(["--tasks", "cartpole-swingup", "--seeds", seeds, "--out", str(tmp_path / "agg")])
    assert exit_info.value.code == 2 and f"--seeds: must be at least 1, got {seeds}" in capsys.readouterr().err


def test_loading_no_seeds_is_a_clear_error(tmp_path):
    from sb3_tdmpc_pc2.experiments.evaluations import load_runs, read_evaluations

    with pytest.raises(ValueError, match="no seeds to load"):
        load_runs(tmp_path, ["sac"], [])
    table = tmp_path / "evaluations.csv"
    table.write_text("algo,seed,timesteps,mean_reward,run_seconds\nsac,0,100,-1.0,1.0\n")
    with pytest.raises(ValueError, match="no seeds to load"):
        read_evaluations(table, ["sac"], [])
