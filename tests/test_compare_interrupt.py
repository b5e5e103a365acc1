"""compare --backend local: one Ctrl-C (SIGINT to the process group) stops the whole grid, and run.json records
only what happened (issue 31)."""

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("rliable")

ROOT = Path(__file__).resolve().parents[1]
TINY_SAC = """
Pendulum-v1:
  policy: MlpPolicy
  n_timesteps: 100000
  learning_starts: 100
  batch_size: 32
  policy_kwargs: "dict(net_arch=[32, 32])"
"""


def test_one_ctrl_c_stops_the_local_grid_cleanly(tmp_path):
    conf = tmp_path / "conf"
    conf.mkdir()
    (conf / "sac.yml").write_text(TINY_SAC)
    out, log = tmp_path / "out", tmp_path / "compare.log"
    command = [sys.executable, "-m", "sb3_tdmpc_pc2.experiments.compare", "--env", "Pendulum-v1", "--algos", "sac"]
    command += ["--seeds", "2", "--timesteps", "100000", "--eval-freq", "200", "--eval-episodes", "1"]
    command += ["--out", str(out), "--conf-dir", str(conf), "--backend", "local", "--num-cpus", "1"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    with open(log, "w") as file:  # its own process group, as a terminal's foreground job: Ctrl-C reaches them all
        process = subprocess.Popen(
            command, cwd=ROOT, env=env, stdout=file, stderr=subprocess.STDOUT, start_new_session=True
        )
    try:
        deadline = time.monotonic() + 180
        while "sac seed_0: 400/100000 steps" not in log.read_text():  # past its first checkpoint (200)
            assert process.poll() is None and time.monotonic() < deadline, log.read_text()[-3000:]
            time.sleep(0.2)
        os.killpg(process.pid, signal.SIGINT)  # one Ctrl-C
        try:
            code = process.wait(timeout=60)
        except subprocess.TimeoutExpired:
            pytest.fail("one Ctrl-C did not stop compare:\n" + log.read_text()[-3000:])
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
        process.wait()
    text = log.read_text()
    assert code == 130, text[-3000:]
    assert "attempt 2" not in text and "Traceback" not in text, text[-3000:]  # not retried, no traceback
    assert text.strip().splitlines()[-1].startswith("compare: interrupted"), text[-3000:]
    run = out / "runs" / "sac" / "seed_0"
    info = json.loads((run / "run.json").read_text())
    checkpoint = json.loads((run / "checkpoint" / "checkpoint.json").read_text())["timesteps"]
    # one attempt, interrupted, which ran up to its last checkpoint (where the run resumes): no phantom attempt
    assert not info["done"] and len(info["attempts"]) == 1, info
    assert info["attempts"][0]["start_step"] == 0 and info["attempts"][0]["interrupted"] is True
    assert info["attempts"][0]["end_step"] == info["steps"] == checkpoint >= 200
    assert "interrupted at step" in (run / "stdout.log").read_text()
    assert not (out / "runs" / "sac" / "seed_1" / "run.json").exists()  # waiting for the one worker: never started
