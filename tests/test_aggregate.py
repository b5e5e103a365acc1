"""The cross-task aggregate (``python -m sb3_tdmpc_pc2.experiments.aggregate``) against hand-computed figures."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from sb3_tdmpc_pc2.experiments import aggregate

# Returns at step 100 per task and algorithm, seeds 0, 1, 2 (step 50 is an earlier evaluation).
FINAL = {
    "task-a": {"x": [1000.0, 800.0, 700.0], "y": [700.0, 650.0, 600.0]},
    "task-b": {"x": [600.0, 500.0, 0.0], "y": [550.0, 450.0, 350.0]},
}


def write_run(root: Path, task: str, algo: str, seed: int, steps: list[int], returns: list[float]) -> None:
    run = root / task / "runs" / algo / f"seed_{seed}"
    run.mkdir(parents=True)
    rows = ["timesteps,mean_reward,mean_reward_pi,q_estimate,mc_return,value_bias_pct"]
    rows += [f"{s},{r},{r},1.0,1.0,{10.0 * (seed + 1)}" for s, r in zip(steps, returns, strict=True)]
    (run / "evaluations.csv").write_text("\n".join(rows) + "\n")
    (run / "run.json").write_text(
        json.dumps({"attempts": [{"seconds": 600.0}], "done": True, "steps": steps[-1], "timesteps_requested": 100})
    )


@pytest.fixture
def runs(tmp_path: Path) -> Path:
    root = tmp_path / "compare"
    for task, per_algo in FINAL.items():
        for algo, finals in per_algo.items():
            for seed, final in enumerate(finals):
                write_run(root, task, algo, seed, [50, 100], [final / 2, final])
    # task-c: seed 2 of y only reached step 50, so the task is left out of the aggregate at step 100
    for algo in ("x", "y"):
        for seed in range(3):
            steps = [50] if (algo, seed) == ("y", 2) else [50, 100]
            write_run(root, "task-c", algo, seed, steps, [100.0] * len(steps))
    reference = tmp_path / "reference" / "tdmpc2"
    reference.mkdir(parents=True)
    (reference / "task-a.csv").write_text("step,reward,seed\n0,1.0,0\n100,800.0,0\n100,900.0,1\n")
    (reference / "task-b.csv").write_text("step,reward,seed\n100,500.0,0\n100,600.0,1\n")
    return tmp_path


def _main(runs: Path, *extra: str) -> str:
    return aggregate.main(
        [
            "--tasks", "task-a", "task-b", "task-c",
            "--algos", "x", "y",
            "--step", "100",
            "--runs-dir", str(runs / "compare"),
            "--reference", str(runs / "reference"),
            "--bootstrap-reps", "200",
            "--no-action-dims",
            "--out", str(runs / "out"),
            *extra,
        ]
    )  # fmt: skip


def test_aggregate_figures_match_hand_computed_values(runs: Path) -> None:
    text = _main(runs)
    # x pooled / 1000: [0, .5, .6, .7, .8, 1.0]: IQM drops one run at each end -> 0.65; the mean is 0.6
    assert re.search(r"\| x \| 0\.650 \[[\d.]+, [\d.]+\] \| 0\.600 \[", text)
    # y pooled: [.35, .45, .55, .6, .65, .7] -> IQM mean(.45, .55, .6, .65) = 0.5625, mean 0.55
    assert re.search(r"\| y \| 0\.562 \[[\d.]+, [\d.]+\] \| 0\.550 \[", text)
    # P(x > y): task a 8.5 / 9 (one tie counts half), task b 5 / 9 -> 0.75
    assert "P(x > y), averaged over tasks: 0.750 [" in text
    # published means 850 and 550; y's IQM (the mean of 3 seeds) 650 and 450
    assert "| task-a | – | 833.3 | 0.980 | +20.0 | 650.0 | 0.765 | +20.0 | 850.0 |" in text
    assert "| task-b | – | 366.7 | 0.667 | +20.0 | 450.0 | 0.818 | +20.0 | 550.0 |" in text
    assert f"y **{np.mean([650 / 850, 450 / 550]):.3f}**" in text
    assert "Not yet complete (left out): task-c." in text
    assert (runs / "out" / "aggregate.png").stat().st_size > 10_000
    stored = json.loads((runs / "out" / "scores.json").read_text())
    assert stored["tasks"] == ["task-a", "task-b"]
    assert stored["scores"]["x"] == [[1.0, 0.6], [0.8, 0.5], [0.7, 0.0]]


def test_intervals_contain_the_point_and_the_pair_order_matters(runs: Path) -> None:
    scores = {
        "x": np.array([[1.0, 0.6], [0.8, 0.5], [0.7, 0.0]]),
        "y": np.array([[0.7, 0.55], [0.65, 0.45], [0.6, 0.35]]),
    }
    estimates = aggregate.aggregate_estimates(scores, reps=300)
    for algo in scores:
        for stat in ("iqm", "mean"):
            point, (low, high) = estimates[algo][stat]
            assert low <= point <= high
    forward, _ = aggregate.probability_of_improvement(scores["x"], scores["y"], reps=100)
    backward, _ = aggregate.probability_of_improvement(scores["y"], scores["x"], reps=100)
    assert forward == pytest.approx(0.75) and backward == pytest.approx(0.25)


def test_no_complete_task_is_a_clear_error(runs: Path) -> None:
    with pytest.raises(ValueError, match=r"No task has every run evaluated at step 100.*task-c"):
        aggregate.main(
            ["--tasks", "task-c", "--algos", "x", "y", "--step", "100", "--runs-dir", str(runs / "compare"),
             "--no-action-dims", "--out", str(runs / "out")]
        )  # fmt: skip


def test_action_dims_from_the_registered_envs() -> None:
    assert aggregate.action_dims(["Pendulum-v1", "no-such-env-v0"]) == {"Pendulum-v1": 1, "no-such-env-v0": None}


def _points(report: str) -> str:
    """The report without its CI bounds."""
    return re.sub(r" \[[\d.]+, [\d.]+\]", "", report)


def test_published_evaluations_round_trip_and_stand_in_for_the_runs(runs: Path) -> None:
    import shutil

    from sb3_tdmpc_pc2.experiments.evaluations import load_runs, read_evaluations, write_evaluations

    from_runs = _main(runs)
    for task in FINAL:
        folder = runs / "compare" / task
        loaded = load_runs(folder, ["x", "y"], range(3))
        write_evaluations(folder / "evaluations.csv", loaded)
        back = read_evaluations(folder / "evaluations.csv", ["x", "y"], range(3))
        for algo in loaded:
            assert set(back[algo]) == set(loaded[algo])
            for key in ("timesteps", "seconds", "mean_reward", "value_bias_pct", "q_estimate"):
                np.testing.assert_allclose(back[algo][key], loaded[algo][key])
        shutil.rmtree(folder / "runs")
    # the published tables alone give the same aggregate, CI bounds included (the bootstrap is seeded)
    assert _main(runs) == from_runs
    with pytest.raises(ValueError, match=r"no evaluations of z seed\(s\) \[0, 1, 2\]; it holds \['x', 'y'\]"):
        read_evaluations(runs / "compare" / "task-a" / "evaluations.csv", ["z"], range(3))


def test_a_table_with_runs_of_both_protocols_is_read_one_protocol_at_a_time(runs: Path) -> None:
    import pandas as pd

    from sb3_tdmpc_pc2.experiments.evaluations import load_runs, read_evaluations, write_evaluations

    folder = runs / "compare" / "task-a"
    write_evaluations(folder / "evaluations.csv", load_runs(folder, ["x", "y"], range(3)))
    fixed = pd.read_csv(folder / "evaluations.csv").assign(protocol="fixed")
    paper = fixed.assign(protocol="paper", mean_reward=fixed["mean_reward"] + 1000.0)
    pd.concat([fixed, paper]).to_csv(folder / "evaluations.csv", index=False)
    with pytest.raises(ValueError, match=r"holds x's evaluations under more than one protocol \(fixed, paper\)"):
        read_evaluations(folder / "evaluations.csv", ["x"], range(3))
    for protocol, offset in (("fixed", 0.0), ("paper", 1000.0)):
        back = read_evaluations(folder / "evaluations.csv", ["x"], range(3), protocol)
        np.testing.assert_allclose(
            back["x"]["mean_reward"] - offset, load_runs(folder, ["x"], range(3))["x"]["mean_reward"]
        )
        assert set(back["x"]["protocol"]) == {protocol}
    import shutil

    shutil.rmtree(folder / "runs")
    assert aggregate.load_task(runs / "compare", "task-a", ["x", "y"], 3, 100) is None
    reason = aggregate.missing_reason(runs / "compare", "task-a", ["x", "y"], 3, 100)
    assert "more than one protocol" in reason and "--protocol" in reason
    assert aggregate.load_task(runs / "compare", "task-a", ["x", "y"], 3, 100, "paper") is not None


def test_tasks_from_an_earlier_scores_file(runs: Path) -> None:
    import shutil

    first = _main(runs)
    import matplotlib.image

    assert matplotlib.image.imread(runs / "out" / "aggregate.png").shape[1] == 1320  # intervals and curves
    earlier = runs / "earlier_scores.json"
    shutil.copy(runs / "out" / "scores.json", earlier)
    assert json.loads(earlier.read_text())["value_bias_iqm"]["y"] == {"task-a": 20.0, "task-b": 20.0}
    shutil.rmtree(runs / "compare" / "task-a" / "runs")  # task-a's runs are gone; its scores remain
    without = _main(runs)
    assert "task-a" not in without.split("\n| task |")[1]  # left out without --scores
    merged = _main(runs, "--scores", str(earlier))

    def tables(report: str) -> list[str]:
        return [line for line in _points(report).splitlines() if line.startswith(("| x |", "| y |", "P(x", "| task-"))]

    assert tables(merged) == tables(first)
    assert f"The scores at 100 of task-a come from {earlier} (an earlier aggregate" in merged
    assert matplotlib.image.imread(runs / "out" / "aggregate.png").shape[1] == 780  # no curves: one panel
    stored = json.loads((runs / "out" / "scores.json").read_text())
    assert stored["tasks"] == ["task-a", "task-b"] and stored["scores"]["x"] == [[1.0, 0.6], [0.8, 0.5], [0.7, 0.0]]
    stale = json.loads(earlier.read_text()) | {"step": 50}
    earlier.write_text(json.dumps(stale))
    with pytest.raises(ValueError, match=r"scores at step 50 / 1000, not at --step 100 / --scale 1000"):
        _main(runs, "--scores", str(earlier))


def test_the_bootstrap_is_seeded_and_leaves_numpys_global_state_alone(runs: Path) -> None:
    """rliable's stratified bootstrap draws from numpy's global generator (its random_state is not used for the
    indices): the CI bounds varied between calls (issue 31). Seeded, they are the same for the same --seed."""
    scores = {
        "x": np.array([[1.0, 0.6], [0.8, 0.5], [0.7, 0.0], [0.9, 0.4]]),
        "y": np.array([[0.7, 0.55], [0.65, 0.45], [0.6, 0.35], [0.2, 0.3]]),
    }
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    first = aggregate.aggregate_estimates(scores, reps=300)
    assert np.array_equal(np.random.get_state()[1], before)  # the caller's random stream is not consumed
    assert aggregate.aggregate_estimates(scores, reps=300) == first
    assert aggregate.aggregate_estimates(scores, reps=300, seed=1) != first
    pair = aggregate.probability_of_improvement(scores["x"], scores["y"], reps=300)
    assert aggregate.probability_of_improvement(scores["x"], scores["y"], reps=300) == pair
    text = _main(runs)
    assert _main(runs) == text and "(200 replicates, seed 0, rliable)" in text  # the whole report, CIs included
    assert _main(runs, "--seed", "7") != text


def _git(folder: Path, *args: str) -> None:
    import subprocess

    subprocess.run(
        ["git", "-c", "user.name=t", "-c", "user.email=t@t", "-C", str(folder), *args], check=True, capture_output=True
    )


def test_tracked_results_are_not_overwritten_without_force(runs: Path) -> None:
    """The literal documented command writes into the tracked results/dmc/: it may reproduce the committed files
    (then nothing changes), but other figures are refused unless --force."""
    import shutil

    if shutil.which("git") is None:
        pytest.skip("no git")
    out = runs / "out"
    _main(runs)
    _git(runs, "init", "-q")
    _git(runs, "add", "out")
    _git(runs, "commit", "-q", "-m", "results")
    committed = {name: (out / name).read_bytes() for name in ("results.md", "scores.json", "aggregate.png")}
    text = _main(runs)  # the same data and seed: the committed results, reproduced
    assert {name: (out / name).read_bytes() for name in committed} == committed
    refused = r"holds results\.md, scores\.json, aggregate\.png, tracked by git, and this report changes results\.md: "
    with pytest.raises(ValueError, match=refused + "pass --force"):
        _main(runs, "--seed", "7")  # other CI bounds
    assert {name: (out / name).read_bytes() for name in committed} == committed
    forced = _main(runs, "--seed", "7", "--force")
    assert (out / "results.md").read_text() == forced != text
