"""compare: a tiny grid as local Ray tasks, a crashed run that resumes, rliable aggregation and the report."""

import json
import pickle

import numpy as np
import pytest

pytest.importorskip("ray")
pytest.importorskip("rliable")

from sb3_tdmpc_pc2.compare import interval_estimates, main  # noqa: E402

TINY_TDMPC = """
Pendulum-v1:
  policy: TDMPCPolicy
  n_timesteps: 300
  learning_starts: 100
  pretrain_steps: 10
  batch_size: 16
  buffer_size: 2000
  num_samples: 16
  num_elites: 4
  num_pi_trajs: 2
  iterations: 2
  policy_kwargs: "dict(latent_dim=16, mlp_dim=32, enc_dim=32, num_q=2)"
"""
TINY_SAC = """
Pendulum-v1:
  policy: MlpPolicy
  n_timesteps: 300
  learning_starts: 100
  batch_size: 32
  policy_kwargs: "dict(net_arch=[32, 32])"
"""


def test_tiny_grid_with_a_crash_resumes_and_reports(tmp_path):
    conf = tmp_path / "conf"
    conf.mkdir()
    (conf / "tdmpcpc2.yml").write_text(TINY_TDMPC)
    (conf / "sac.yml").write_text(TINY_SAC)
    reference = tmp_path / "reference" / "tdmpc2"
    reference.mkdir(parents=True)
    (reference / "Pendulum-v1.csv").write_text("step,reward,seed\n0,-1200,1\n300,-900,1\n0,-1000,2\n300,-700,2\n")
    out = tmp_path / "out"
    args = ["--env", "Pendulum-v1", "--algos", "tdmpcpc2", "sac", "--seeds", "2", "--timesteps", "300",
            "--eval-freq", "150", "--eval-episodes", "1", "--save-freq", "100", "--out", str(out),
            "--conf-dir", str(conf), "--reference", str(tmp_path / "reference"), "--num-cpus", "2",
            "--bootstrap-reps", "50"]
    table = main([*args, "--fault-at", "sac:1:250"])  # that run's process is killed (SIGKILL) at step 250

    for algo in ("tdmpcpc2", "sac"):
        for seed in (0, 1):
            run = out / "runs" / algo / f"seed_{seed}"
            info = json.loads((run / "run.json").read_text())
            starts = [0, 200] if (algo, seed) == ("sac", 1) else [0]  # resumed from its checkpoint, not restarted
            assert info["done"] and [a["start_step"] for a in info["attempts"]] == starts
            assert info["attempts"][-1]["end_step"] == 300
            rows = (run / "evaluations.csv").read_text().splitlines()
            assert [int(r.split(",")[0]) for r in rows[1:]] == [150, 300]
            assert len(rows[0].split(",")) == (6 if algo == "tdmpcpc2" else 2)
    assert (out / "learning_curves.png").stat().st_size > 10_000 and (out / "value_bias.png").stat().st_size > 10_000
    assert table == (out / "results.md").read_text()
    lines = {line.split(" | ")[0].strip("| "): line for line in table.splitlines() if line.startswith("| ")}
    assert lines["tdmpcpc2"].split(" | ")[1:3] == ["2", "300"] and lines["sac"].split(" | ")[-2] == "-"

    mtimes = {p: p.stat().st_mtime for p in out.glob("runs/*/*/evaluations.csv")}
    assert main(args) == table  # finished runs are not rerun; the same report again
    assert {p: p.stat().st_mtime for p in mtimes} == mtimes


def test_interval_estimates_are_iqm_and_mean_with_cis():
    scores = np.array([[0.0, 10.0], [1.0, 20.0], [2.0, 30.0], [100.0, 40.0]])  # 4 runs, 2 steps
    estimates = interval_estimates(scores, reps=200)
    iqm, iqm_ci = estimates["iqm"]
    mean, mean_ci = estimates["mean"]
    np.testing.assert_allclose(iqm, [1.5, 25.0])  # the middle two runs
    np.testing.assert_allclose(mean, [25.75, 25.0])
    assert np.all(iqm_ci[0] <= iqm) and np.all(iqm <= iqm_ci[1]) and np.all(mean_ci[0] <= mean_ci[1])
    for ci in (iqm_ci, mean_ci):  # bootstrap statistics stay within the data, and vary
        assert np.all(ci[0] >= scores.min(0)) and np.all(ci[1] <= scores.max(0)) and np.all(ci[1] > ci[0])


def test_local_backend_resumes_ppo_with_its_normalisation(tmp_path):
    conf = tmp_path / "conf"
    conf.mkdir()
    (conf / "ppo.yml").write_text(
        "Pendulum-v1:\n  policy: MlpPolicy\n  n_timesteps: 256\n  normalize: true\n  n_steps: 64\n  batch_size: 32\n"
        "  n_epochs: 1\n  policy_kwargs: \"dict(net_arch=[16])\"\n"
    )
    out = tmp_path / "out"
    table = main(["--env", "Pendulum-v1", "--algos", "ppo", "--seeds", "1", "--timesteps", "256", "--eval-freq", "128",
                  "--eval-episodes", "1", "--out", str(out), "--conf-dir", str(conf), "--backend", "local",
                  "--bootstrap-reps", "20", "--fault-at", "ppo:0:200"])
    run = out / "runs" / "ppo" / "seed_0"
    info = json.loads((run / "run.json").read_text())
    assert [a["start_step"] for a in info["attempts"]] == [0, 128] and info["done"]
    assert {p.name for p in (run / "checkpoint").iterdir()} == {"checkpoint.json", "model_256.zip", "vecnormalize_256.pkl"}
    with open(run / "checkpoint" / "vecnormalize_256.pkl", "rb") as file:
        # 256 steps and the first reset of each attempt: the statistics of the first 128 steps carried over
        assert pickle.load(file).obs_rms.count == pytest.approx(256 + 2, abs=0.01)
    assert [int(r.split(",")[0]) for r in (run / "evaluations.csv").read_text().splitlines()[1:]] == [128, 256]
    assert "| ppo | 1 | 256 |" in table and (out / "value_bias.png").exists()
