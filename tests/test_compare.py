"""compare: a tiny grid as local Ray tasks, a crashed run that resumes, rliable aggregation and the report."""

import contextlib
import functools
import json
import os
import pickle
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray")
pytest.importorskip("rliable")

from sb3_tdmpc_pc2.experiments.compare import main  # noqa: E402
from sb3_tdmpc_pc2.experiments.statistics import interval_estimates  # noqa: E402

#: The repository root (the folder that holds sb3_tdmpc_pc2/ and envs/).
ROOT = Path(__file__).resolve().parents[1]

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


def test_tiny_grid_with_a_crash_resumes_and_reports(tmp_path, capsys):
    conf = tmp_path / "conf"
    conf.mkdir()
    (conf / "tdmpcpc2.yml").write_text(TINY_TDMPC)
    (conf / "sac.yml").write_text(TINY_SAC)
    reference = tmp_path / "reference" / "tdmpc2"
    reference.mkdir(parents=True)
    (reference / "Pendulum-v1.csv").write_text("step,reward,seed\n0,-1200,1\n300,-900,1\n0,-1000,2\n300,-700,2\n")
    out = tmp_path / "out"
    args = [
        "--env",
        "Pendulum-v1",
        "--algos",
        "tdmpcpc2",
        "sac",
        "--seeds",
        "2",
        "--timesteps",
        "300",
        "--eval-freq",
        "150",
        "--eval-episodes",
        "1",
        "--save-freq",
        "100",
        "--out",
        str(out),
        "--conf-dir",
        str(conf),
        "--reference",
        str(tmp_path / "reference"),
        "--num-cpus",
        "2",
        "--bootstrap-reps",
        "50",
    ]
    table = main([*args, "--fault-at", "sac:1:250"])  # that run's process is killed (SIGKILL) at step 250
    progress = [line for line in capsys.readouterr().out.splitlines() if line.startswith("compare: ")]

    for algo in ("tdmpcpc2", "sac"):
        for seed in (0, 1):
            run = out / "runs" / algo / f"seed_{seed}"
            info = json.loads((run / "run.json").read_text())
            starts = [0, 200] if (algo, seed) == ("sac", 1) else [0]  # resumed from its checkpoint, not restarted
            assert info["done"] and [a["start_step"] for a in info["attempts"]] == starts
            assert info["attempts"][-1]["end_step"] == 300
            rows = (run / "evaluations.csv").read_text().splitlines()
            assert [int(r.split(",")[0]) for r in rows[1:]] == [150, 300]
            assert rows[0].split(",")[-1] == "protocol" and len(rows[0].split(",")) == (7 if algo == "tdmpcpc2" else 3)
    assert (out / "learning_curves.png").stat().st_size > 10_000 and (out / "value_bias.png").stat().st_size > 10_000
    assert table == (out / "results.md").read_text()
    lines = {line.split(" | ")[0].strip("| "): line for line in table.splitlines() if line.startswith("| ")}
    assert lines["tdmpcpc2"].split(" | ")[1:3] == ["2", "300"] and lines["sac"].split(" | ")[-2] == "-"

    mtimes = {p: p.stat().st_mtime for p in out.glob("runs/*/*/evaluations.csv")}
    assert main(args) == table  # finished runs are not rerun; the same report again
    assert {p: p.stat().st_mtime for p in mtimes} == mtimes

    # Progress while it ran (issue 20): a line per attempt, per evaluation and per finished run.
    assert progress[0] == (
        "compare: 4 runs on a local Ray instance; a line per evaluation below, each run's training "
        "log in runs/NAME/seed_S/stdout.log"
    )
    for algo in ("tdmpcpc2", "sac"):
        for seed in (0, 1):
            lines = [line.split(": ", 2)[2] for line in progress if line.startswith(f"compare: {algo} seed_{seed}: ")]
            evaluations = [line for line in lines if " steps (" in line]
            assert [line.split(" steps")[0] for line in evaluations] == ["150/300", "300/300"], lines
            assert re.fullmatch(r"150/300 steps \(50 %\), eval return -\d+\.\d, about \dm\d\ds left", evaluations[0])
            assert re.fullmatch(r"300/300 steps \(100 %\), eval return -\d+\.\d", evaluations[1])
            attempts = ["attempt 1 starts (300 steps)"] + (
                ["attempt 2 resumes from step 200 (300 steps)"] if (algo, seed) == ("sac", 1) else []
            )
            assert [line for line in lines if line.startswith("attempt")] == attempts
            assert re.fullmatch(rf"done, 300 steps in \dm\d\ds \({len(attempts)} attempts?\)", lines[-1])
            # The run's log carries SB3's metrics (it used to hold only the hyperparameters).
            log = (out / "runs" / algo / f"seed_{seed}" / "stdout.log").read_text()
            for key in (
                "| rollout/",
                "ep_rew_mean",
                "| train/",
                "consistency_loss" if algo == "tdmpcpc2" else "actor_loss",
                "| eval/",
                "mean_reward",
            ):
                assert key in log, (algo, seed, key)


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
        '  n_epochs: 1\n  policy_kwargs: "dict(net_arch=[16])"\n'
    )
    out = tmp_path / "out"
    table = main(
        [
            "--env",
            "Pendulum-v1",
            "--algos",
            "ppo",
            "--seeds",
            "1",
            "--timesteps",
            "256",
            "--eval-freq",
            "128",
            "--eval-episodes",
            "1",
            "--out",
            str(out),
            "--conf-dir",
            str(conf),
            "--backend",
            "local",
            "--bootstrap-reps",
            "20",
            "--fault-at",
            "ppo:0:200",
        ]
    )
    run = out / "runs" / "ppo" / "seed_0"
    info = json.loads((run / "run.json").read_text())
    assert [a["start_step"] for a in info["attempts"]] == [0, 128] and info["done"]
    assert {p.name for p in (run / "checkpoint").iterdir()} == {
        "checkpoint.json",
        "model_256.zip",
        "vecnormalize_256.pkl",
    }
    with open(run / "checkpoint" / "vecnormalize_256.pkl", "rb") as file:
        # 256 steps and the first reset of each attempt: the statistics of the first 128 steps carried over
        assert pickle.load(file).obs_rms.count == pytest.approx(256 + 2, abs=0.01)
    assert [int(r.split(",")[0]) for r in (run / "evaluations.csv").read_text().splitlines()[1:]] == [128, 256]
    assert "| ppo | 1 | 256 |" in table and (out / "value_bias.png").exists()


PPO_VARIANT = """
algo: ppo  # a variant: its own name, PPO's class
Pendulum-v1:
  policy: MlpPolicy
  n_timesteps: 150
  n_envs: 2
  n_steps: 64
  batch_size: 64
  n_epochs: 1
  policy_kwargs: "dict(net_arch=[16])"
"""


def test_ppo_variant_evaluates_on_the_grid_and_reports_the_steps_it_ran(tmp_path):
    conf = tmp_path / "conf"
    conf.mkdir()
    (conf / "ppo_small.yml").write_text(PPO_VARIANT)
    out = tmp_path / "out"
    table = main(
        [
            "--env",
            "Pendulum-v1",
            "--algos",
            "ppo_small",
            "--seeds",
            "1",
            "--timesteps",
            "150",
            "--eval-freq",
            "50",
            "--eval-episodes",
            "1",
            "--out",
            str(out),
            "--conf-dir",
            str(conf),
            "--backend",
            "local",
            "--bootstrap-reps",
            "20",
        ]
    )
    run = out / "runs" / "ppo_small" / "seed_0"
    # Rollouts of 2 x 64 steps: PPO stops at 256; evaluations on the grid up to 150, then at the last step.
    assert [int(r.split(",")[0]) for r in (run / "evaluations.csv").read_text().splitlines()[1:]] == [50, 100, 150, 256]
    info = json.loads((run / "run.json").read_text())
    assert (info["steps"], info["timesteps_requested"]) == (256, 150)
    assert "| ppo_small | 1 | 256 |" in table and "ppo_small ran 256 steps for --timesteps 150" in table
    assert (run / "final_model.zip").is_file()


def test_algos_names_map_to_their_config_and_algorithm(tmp_path):
    from sb3_tdmpc_pc2.experiments.configs import resolve_algos

    (tmp_path / "tdmpcpc2_tiny.yml").write_text("algo: tdmpcpc2\n" + TINY_TDMPC)
    (tmp_path / "sac.yml").write_text(TINY_SAC)
    (tmp_path / "nameless.yml").write_text(TINY_SAC)
    (tmp_path / "typo.yml").write_text("algo: sacc\n" + TINY_SAC)
    assert resolve_algos(["tdmpcpc2_tiny", "sac"], tmp_path) == {
        "tdmpcpc2_tiny": ("tdmpcpc2", (tmp_path / "tdmpcpc2_tiny.yml").resolve()),
        "sac": ("sac", (tmp_path / "sac.yml").resolve()),
    }
    with pytest.raises(ValueError, match="nameless is not an algorithm and .* has no algo: key"):
        resolve_algos(["nameless"], tmp_path)
    with pytest.raises(ValueError, match="says algo: sacc"):
        resolve_algos(["typo"], tmp_path)
    with pytest.raises(ValueError, match="no config .*missing.yml"):
        resolve_algos(["missing"], tmp_path)


def test_derived_variants_run_side_by_side_under_their_names(tmp_path):
    from sb3_tdmpc_pc2 import TDMPCPC2

    conf = tmp_path / "conf"
    conf.mkdir()
    (conf / "tdmpcpc2.yml").write_text(TINY_TDMPC)
    (conf / "awac.yml").write_text("algo: tdmpcpc2\nbase: tdmpcpc2.yml\nhyperparams:\n  policy_objective: awac\n")
    out = tmp_path / "out"
    table = main(
        [
            "--env",
            "Pendulum-v1",
            "--algos",
            "tdmpcpc2",
            "awac",
            "--seeds",
            "1",
            "--timesteps",
            "200",
            "--eval-freq",
            "200",
            "--eval-episodes",
            "1",
            "--out",
            str(out),
            "--conf-dir",
            str(conf),
            "--num-cpus",
            "2",
            "--bootstrap-reps",
            "20",
            "--backend",
            "local",
            "--report-steps",
            "150",
            "200",
        ]
    )
    rows = [line.split(" | ")[0].strip("| ") for line in table.splitlines() if line.startswith("| ")]
    assert {"tdmpcpc2", "awac"} <= set(rows)
    # --report-steps: one row per algo and step; 150 falls back to the last evaluation before it (none here)
    at_steps = [
        line.split(" | ")[:2] for line in table.split("At selected steps")[1].splitlines() if line.startswith("| ")
    ]
    assert ["| tdmpcpc2", "200"] in at_steps and ["| awac", "200"] in at_steps
    assert not any(step.startswith("150") for _, step in at_steps)
    spec = json.loads((out / "runs" / "awac" / "seed_0" / "spec.json").read_text())
    assert spec["algo"] == "tdmpcpc2" and spec["hyperparams"]["policy_objective"] == "awac"
    assert spec["hyperparams"]["num_samples"] == 16  # the base's entry, one key changed
    for name, objective in (("awac", "awac"), ("tdmpcpc2", "tdmpcpc2")):
        model = TDMPCPC2.load(out / "runs" / name / "seed_0" / "final_model.zip")
        assert model.policy_objective == objective


@pytest.mark.parametrize("folder, env_id", [("", "dog-trot"), ("cpu_small", "cartpole-swingup")])
def test_shipped_variant_configs_derive_from_their_algorithm(folder, env_id):
    from sb3_tdmpc_pc2.experiments.configs import _entry, resolve_algos
    from sb3_tdmpc_pc2.zoo import CONFIG_DIR

    conf = CONFIG_DIR / folder if folder else CONFIG_DIR
    variants = {
        "tdmpc_bc": ("policy_objective", "tdmpc_bc"),
        "tdmpc_bc_mean": ("policy_objective", "tdmpc_bc_mean"),
        "bc": ("policy_objective", "bc"),
        "awac": ("policy_objective", "awac"),
        "tdmpcpc2_mix": ("nominal_policy_prob", 0.5),
        "tdmpc2_mix": ("nominal_policy_prob", 0.5),
    }
    resolved = resolve_algos(list(variants), conf)
    for name, (key, value) in variants.items():
        algo, config = resolved[name]
        entry, base = _entry(config, env_id), _entry(conf / f"{algo}.yml", env_id)
        assert entry == {**base, key: value}


def test_reference_must_exist_and_hold_the_env(tmp_path):
    args = ["--env", "Pendulum-v1", "--algos", "sac", "--timesteps", "100", "--out", str(tmp_path / "out")]
    with pytest.raises(ValueError, match="no such folder"):
        main([*args, "--reference", str(tmp_path / "nowhere")])
    (tmp_path / "reference" / "tdmpc2").mkdir(parents=True)
    (tmp_path / "reference" / "tdmpc2" / "dog-run.csv").write_text("step,reward,seed\n")
    with pytest.raises(ValueError, match=r"no NAME/Pendulum-v1\.csv \(found: tdmpc2/dog-run\.csv\)"):
        main([*args, "--reference", str(tmp_path / "reference")])
    assert not (tmp_path / "out").exists()  # refused before anything ran


def test_rerun_extends_a_longer_request_and_refuses_other_settings(tmp_path):
    conf = tmp_path / "conf"
    conf.mkdir()
    (conf / "sac.yml").write_text(TINY_SAC)  # SB3's default buffer_size: 1M steps
    out = tmp_path / "out"
    args = [
        "--env",
        "Pendulum-v1",
        "--algos",
        "sac",
        "--seeds",
        "1",
        "--eval-freq",
        "100",
        "--eval-episodes",
        "1",
        "--out",
        str(out),
        "--conf-dir",
        str(conf),
        "--backend",
        "local",
        "--bootstrap-reps",
        "20",
    ]
    main([*args, "--timesteps", "200"])
    run = out / "runs" / "sac" / "seed_0"
    checkpoint = {p.name: p.stat().st_size for p in (run / "checkpoint").iterdir()}
    assert set(checkpoint) == {"checkpoint.json", "model_200.zip", "replay_buffer_200.pkl"}
    assert checkpoint["replay_buffer_200.pkl"] < 100_000  # 200 filled rows, not the 1M-step capacity (39 MB)

    table = main([*args, "--timesteps", "300"])  # extends the finished run from its final checkpoint
    info = json.loads((run / "run.json").read_text())
    assert [(a["start_step"], a["end_step"]) for a in info["attempts"]] == [(0, 200), (200, 300)] and info["done"]
    assert [int(r.split(",")[0]) for r in (run / "evaluations.csv").read_text().splitlines()[1:]] == [100, 200, 300]
    assert "| sac | 1 | 300 |" in table
    assert {p.name for p in (run / "checkpoint").iterdir()} == {
        "checkpoint.json",
        "model_300.zip",
        "replay_buffer_300.pkl",
    }
    from stable_baselines3 import SAC

    assert SAC.load(run / "final_model.zip").num_timesteps == 300

    with pytest.raises(ValueError, match=r"other settings \(eval_episodes: stored 1, now 2\).*another --out"):
        main([*args, "--timesteps", "300", "--eval-episodes", "2"])
    (conf / "sac.yml").write_text(TINY_SAC.replace("batch_size: 32", "batch_size: 64"))
    with pytest.raises(ValueError, match=r"other settings \(hyperparams\.batch_size: stored 32, now 64\)\. Rerun"):
        main([*args, "--timesteps", "300"])
    (conf / "sac.yml").write_text(TINY_SAC)
    with pytest.raises(ValueError, match="--timesteps 300, more than 200"):
        main([*args, "--timesteps", "200"])
    assert main([*args, "--timesteps", "300"]) == table  # the same settings: nothing reruns


def test_threads_per_run_share_the_cores(monkeypatch):
    from sb3_tdmpc_pc2.experiments.backends import default_threads

    monkeypatch.setattr("os.cpu_count", lambda: 16)
    assert default_threads(None, 4, cluster=False) == 4  # 16 cores, 4 runs at once
    assert default_threads(None, 40, cluster=False) == 1  # more runs than cores: one thread each
    assert default_threads(8, 3, cluster=False) == 2
    assert default_threads(None, 2, cluster=True) == 1  # a cluster's cores are not known here


def _ray_cli() -> str | None:
    """The ``ray`` command: on PATH, or beside this Python (a virtual environment that is not activated)."""
    beside = Path(sys.executable).parent / "ray"
    return shutil.which("ray") or (str(beside) if beside.is_file() else None)


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.mark.skipif(_ray_cli() is None, reason="no `ray` command (pip install 'ray[default]')")
def test_compare_joins_a_two_node_cluster_started_as_the_readme_says(tmp_path):
    """README.md's local cluster (Ray's default token authentication, nodes on 127.0.0.1), joined by --address."""
    ray, port = _ray_cli(), _free_port()
    env = {key: value for key, value in os.environ.items() if key not in ("RAY_AUTH_MODE", "RAY_ADDRESS")}
    env.update(RAY_AUTH_TOKEN=secrets.token_hex(32), RAY_USAGE_STATS_ENABLED="0", OMP_NUM_THREADS="1")
    temp_dir = tempfile.mkdtemp(prefix="ray-", dir="/tmp")  # short: Ray's socket paths must stay under 108 bytes
    node = ["--num-cpus=1", "--node-ip-address=127.0.0.1", "--object-store-memory=100000000", "--block"]
    nodes: list[subprocess.Popen] = []

    def start(*args: str) -> None:  # its own process group: killed as a whole below, and nothing else
        with open(tmp_path / f"node_{len(nodes)}.log", "w") as log:
            nodes.append(
                subprocess.Popen(
                    [ray, "start", *args, *node], env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
                )
            )

    def wait_until(ready: Callable[[], bool], seconds: float = 90) -> bool:
        deadline = time.monotonic() + seconds
        while not ready() and time.monotonic() < deadline:
            time.sleep(0.2)
        return ready()

    def started(index: int) -> bool:  # `ray start` has brought the node up (cheaper to poll than `ray status`)
        log = tmp_path / f"node_{index}.log"
        return nodes[index].poll() is None and log.exists() and "Ray runtime started" in log.read_text()

    def listening(port: int) -> bool:  # the head's GCS accepts connections
        with socket.socket() as sock:
            return sock.connect_ex(("127.0.0.1", port)) == 0

    def alive_nodes() -> int:
        status = subprocess.run(
            [ray, "status", f"--address=127.0.0.1:{port}"], env=env, capture_output=True, text=True, timeout=60
        )
        return status.stdout.count(" node_") if status.returncode == 0 else 0

    try:
        start("--head", f"--port={port}", "--include-dashboard=false", f"--temp-dir={temp_dir}")
        assert wait_until(lambda: listening(port)), (tmp_path / "node_0.log").read_text()[-3000:]
        start(f"--address=127.0.0.1:{port}")  # it waits for the head's node itself
        for index in (0, 1):
            assert wait_until(functools.partial(started, index)), (tmp_path / f"node_{index}.log").read_text()[-3000:]
        assert wait_until(lambda: alive_nodes() == 2, seconds=30)  # registered with the head

        conf = tmp_path / "conf"
        conf.mkdir()
        (conf / "sac.yml").write_text(TINY_SAC)
        out = tmp_path / "out"
        command = [
            sys.executable,
            "-m",
            "sb3_tdmpc_pc2.experiments.compare",
            "--env",
            "Pendulum-v1",
            "--algos",
            "sac",
            "--seeds",
            "2",
            "--timesteps",
            "200",
            "--eval-freq",
            "100",
            "--eval-episodes",
            "1",
            "--out",
            str(out),
            "--conf-dir",
            str(conf),
            "--address",
            f"127.0.0.1:{port}",
            "--bootstrap-reps",
            "20",
        ]
        result = subprocess.run(command, env=env, cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert result.returncode == 0, result.stderr[-3000:]
        lines = result.stdout.splitlines()
        assert lines[0] == (
            f"compare: 2 runs on the Ray cluster at 127.0.0.1:{port}; a line per evaluation below, "
            "each run's training log in runs/NAME/seed_S/stdout.log"
        )
        for seed in (0, 1):
            assert f"compare: sac seed_{seed}: 200/200 steps (100 %)" in result.stdout
        # The two runs (one CPU each) ran at once, one on each node.
        where = {
            json.loads((out / "runs" / "sac" / f"seed_{seed}" / "run.json").read_text())["attempts"][0]["node"]
            for seed in (0, 1)
        }
        assert len(where) == 2 and all("(Ray node " in name for name in where), where
        assert "| sac | 2 | 200 |" in result.stdout

        # Without the token, the driver is refused with the fix (Ray's own message, and where the steps are).
        no_token = {key: value for key, value in env.items() if key != "RAY_AUTH_TOKEN"}
        no_token["HOME"] = str(tmp_path)  # no ~/.ray/auth_token either
        result = subprocess.run(
            [*command, "--out", str(tmp_path / "out2")],
            env=no_token,
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert result.returncode != 0
        error = result.stderr.strip().splitlines()[-1]
        assert error.startswith(f"compare: error: --address 127.0.0.1:{port}: could not join the Ray cluster: ")
        assert "RAY_AUTH_TOKEN" in error and 'README.md, "Ray cluster"' in error
    finally:  # not `ray stop`, which would also stop any other Ray node of this machine
        for process in nodes:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(process.pid, signal.SIGKILL)
            process.wait()
        shutil.rmtree(temp_dir, ignore_errors=True)


def test_progress_lines_follow_the_run_folders(tmp_path):
    """ProgressReporter on hand-written run folders: attempts, evaluations with the time left, resumes, the end;
    what a folder held before (a run being extended) is not reported again."""
    from sb3_tdmpc_pc2.experiments.progress import ProgressReporter

    run, extended = tmp_path / "runs" / "tdmpcpc2" / "seed_0", tmp_path / "runs" / "sac" / "seed_1"
    for folder in (run, extended):
        folder.mkdir(parents=True)

    def write(folder, attempt, start, steps, seconds, rows, done=False):
        (folder / "progress.json").write_text(
            json.dumps(
                {
                    "attempt": attempt,
                    "start_step": start,
                    "started": 1000.0,
                    "timesteps": 1000,
                    "steps": steps,
                    "time": 1000.0 + seconds,
                }
            )
        )
        (folder / "evaluations.csv").write_text("timesteps,mean_reward\n" + "".join(f"{s},{r}\n" for s, r in rows))
        attempts = [{"seconds": 30.0}] * attempt
        (folder / "run.json").write_text(json.dumps({"done": done, "steps": steps, "attempts": attempts}))

    write(extended, 1, 0, 500, 10, [(250, -5.0), (500, -4.0)], done=False)  # finished at 500, now extended to 1000
    lines: list[str] = []
    reporter = ProgressReporter([str(run), str(extended)], write=lines.append)
    reporter.poll()
    assert lines == []  # nothing new anywhere
    write(run, 1, 0, 0, 0, [])
    reporter.poll()
    write(run, 1, 0, 250, 50, [(250, -300.25)])
    reporter.poll()
    write(run, 2, 200, 200, 0, [])  # killed after 250, resumed from the checkpoint at 200
    write(run, 2, 200, 500, 30, [(500, -200.0)])  # (the monitor sees both at once)
    reporter.poll()
    write(run, 2, 200, 1000, 80, [(500, -200.0), (1000, -100.0)], done=True)
    write(extended, 2, 500, 1000, 60, [(250, -5.0), (500, -4.0), (1000, -3.0)], done=True)
    reporter.poll()
    reporter.poll()  # nothing twice
    assert lines == [
        "compare: tdmpcpc2 seed_0: attempt 1 starts (1000 steps)",
        "compare: tdmpcpc2 seed_0: 250/1000 steps (25 %), eval return -300.2, about 2m30s left",
        "compare: tdmpcpc2 seed_0: attempt 2 resumes from step 200 (1000 steps)",
        "compare: tdmpcpc2 seed_0: 500/1000 steps (50 %), eval return -200.0, about 0m50s left",
        "compare: tdmpcpc2 seed_0: 1000/1000 steps (100 %), eval return -100.0",
        "compare: tdmpcpc2 seed_0: done, 1000 steps in 1m00s (2 attempts)",
        "compare: sac seed_1: attempt 2 resumes from step 500 (1000 steps)",
        "compare: sac seed_1: 1000/1000 steps (100 %), eval return -3.0",
        "compare: sac seed_1: done, 1000 steps in 1m00s (2 attempts)",
    ]


def test_cpu_small_configs_cover_every_registered_env():
    """``--conf-dir zoo_configs/cpu_small`` works for every env ID the project registers, and Pendulum-v1."""
    import envs
    from sb3_tdmpc_pc2.experiments.configs import _entry, resolve_algos
    from sb3_tdmpc_pc2.zoo import CONFIG_DIR

    conf = CONFIG_DIR / "cpu_small"
    names = ["tdmpcpc2", "tdmpc2", "tdmpc_bc", "tdmpc_bc_mean", "bc", "awac", "tdmpcpc2_mix", "tdmpc2_mix"]
    resolved = resolve_algos(names, conf)
    env_ids = [*envs.list_envs(), "Pendulum-v1"]
    assert len(env_ids) > 60
    for env_id in env_ids:
        for name in names:
            entry = _entry(resolved[name][1], env_id)
            assert entry["batch_size"] == 64 and "latent_dim=32" in entry["policy_kwargs"], (name, env_id)


def test_cpu_small_medium_configs_change_only_the_model_size():
    """The ``*_medium`` entries are their base's entries with a larger world model and 5 Q heads."""
    from sb3_tdmpc_pc2.experiments.configs import _entry, resolve_algos
    from sb3_tdmpc_pc2.zoo import CONFIG_DIR

    resolved = resolve_algos(["tdmpc2", "tdmpc2_medium", "tdmpcpc2", "tdmpcpc2_medium"], CONFIG_DIR / "cpu_small")
    for base in ("tdmpc2", "tdmpcpc2"):
        assert resolved[f"{base}_medium"][0] == resolved[base][0] == base
        for env_id in ("cheetah-run", "h1hand-walk", "Pendulum-v1"):
            small, medium = _entry(resolved[base][1], env_id), _entry(resolved[f"{base}_medium"][1], env_id)
            small_kwargs, medium_kwargs = small.pop("policy_kwargs"), medium.pop("policy_kwargs")
            assert "latent_dim=64" in medium_kwargs and "num_q=5" in medium_kwargs and "num_q=5" not in small_kwargs
            assert medium == small, (base, env_id)
