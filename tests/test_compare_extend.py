"""compare: extending finished runs to a larger --timesteps as README.md's command does, without --eval-freq."""

import json

import pytest

pytest.importorskip("ray")
pytest.importorskip("rliable")

from sb3_tdmpc_pc2.experiments.compare import main  # noqa: E402

TINY_SAC = """
Pendulum-v1:
  policy: MlpPolicy
  n_timesteps: 200
  learning_starts: 100
  batch_size: 32
  policy_kwargs: "dict(net_arch=[32, 32])"
"""


def test_a_larger_timesteps_extends_runs_made_with_the_default_eval_freq(tmp_path):
    """The default --eval-freq is timesteps / 10 for a new run; extending keeps the runs' own grid (it used to
    be recomputed from the new --timesteps and refused: ``eval_freq: stored 10, now 20``)."""
    conf = tmp_path / "conf"
    conf.mkdir()
    (conf / "sac.yml").write_text(TINY_SAC)
    out = tmp_path / "out"
    args = ["--env", "Pendulum-v1", "--algos", "sac", "--seeds", "1", "--eval-episodes", "1", "--out", str(out)]
    args += ["--conf-dir", str(conf), "--backend", "local", "--bootstrap-reps", "20", "--save-freq", "50"]
    main([*args, "--timesteps", "100"])
    run = out / "runs" / "sac" / "seed_0"

    def grid() -> list[int]:
        return [int(row.split(",")[0]) for row in (run / "evaluations.csv").read_text().splitlines()[1:]]

    assert grid() == list(range(10, 101, 10))
    table = main([*args, "--timesteps", "200"])  # no --eval-freq, as in README.md: extends
    info = json.loads((run / "run.json").read_text())
    assert info["done"] and [(a["start_step"], a["end_step"]) for a in info["attempts"]] == [(0, 100), (100, 200)]
    assert grid() == list(range(10, 201, 10))  # the same grid, continued
    assert json.loads((run / "spec.json").read_text())["eval_freq"] == 10
    assert "| sac | 1 | 200 |" in table
    with pytest.raises(ValueError, match=r"other settings \(eval_freq: stored 10, now 20\)"):
        main([*args, "--timesteps", "200", "--eval-freq", "20"])  # a grid given explicitly must still match
    assert main([*args, "--timesteps", "200", "--eval-freq", "10"]) == table  # nothing reruns
