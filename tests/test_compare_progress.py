"""compare's time-left estimate: from the training steps' speed, not the random seed phase's (issue 31)."""

import json
import re

import pytest

from sb3_tdmpc_pc2.experiments.progress import ProgressReporter, seconds_left

#: SAC on Pendulum-v1 as README.md's cluster example runs it: 3000 steps, an evaluation every 300,
#: 1000 random steps (600 steps/s with the evaluations), then ~100 steps/s with the updates: ~22 s in all.
SEED_RATE, TRAIN_RATE, LEARNING_STARTS, TOTAL = 600.0, 100.0, 1000, 3000


def _time(step: int) -> float:
    return min(step, LEARNING_STARTS) / SEED_RATE + max(step - LEARNING_STARTS, 0) / TRAIN_RATE


def _points(last: int) -> list[tuple[int, float]]:
    return [(step, _time(step)) for step in range(0, last + 1, 300)]


def test_no_estimate_from_the_seed_phase_alone():
    for last in (300, 600, 900):  # random steps only: their speed says nothing of the updates' (it said 0m04s)
        assert seconds_left(_points(last), TOTAL, LEARNING_STARTS) is None


@pytest.mark.parametrize("last", [1200, 1500, 2100, 2700])
def test_the_estimate_follows_the_training_steps(last):
    truth = _time(TOTAL) - _time(last)
    estimate = seconds_left(_points(last), TOTAL, LEARNING_STARTS)
    # just past the seed phase, the seed steps between the last two evaluations count as training: a little long
    assert truth - 1e-9 <= estimate <= 1.15 * truth, (estimate, truth)


def test_without_a_seed_phase_it_is_the_attempts_average_rate():
    assert seconds_left([(200, 1000.0), (500, 1030.0)], 1000, 0) == pytest.approx(50.0)
    assert seconds_left([(0, 0.0), (1000, 10.0)], 1000, 0) is None  # done


def test_the_reporter_prints_the_training_estimate(tmp_path):
    run = tmp_path / "runs" / "sac" / "seed_0"
    run.mkdir(parents=True)
    lines: list[str] = []
    reporter = ProgressReporter([str(run)], write=lines.append)
    for last in (300, 1200):
        history = [[step, 1000.0 + seconds] for step, seconds in _points(last)]
        progress = {"attempt": 1, "start_step": 0, "started": 1000.0, "timesteps": TOTAL, "steps": last}
        progress |= {"time": history[-1][1], "history": history, "learning_starts": LEARNING_STARTS}
        (run / "progress.json").write_text(json.dumps(progress))
        rows = "".join(f"{step},-1000.0\n" for step, _ in _points(last)[1:])
        (run / "evaluations.csv").write_text("timesteps,mean_reward\n" + rows)
        reporter.poll()
    evaluations = [line.split(": ", 2)[2] for line in lines if " steps (" in line]
    assert evaluations[0] == "300/3000 steps (10 %), eval return -1000.0"  # it said "about 0m04s left"
    left = re.fullmatch(r"1200/3000 steps \(40 %\), eval return -1000\.0, about 0m(\d\d)s left", evaluations[3])
    assert left and 18 <= int(left.group(1)) <= 20  # the truth: 18 s
