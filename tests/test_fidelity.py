"""The fidelity report: our loop's runs against the reference's, per algorithm and step."""

import pandas as pd
import pytest

from sb3_tdmpc_pc2.experiments import fidelity


def _table(tmp_path, name, algo, returns_by_seed, steps=(25000, 50000)):
    rows = [
        {
            "algo": algo,
            "seed": seed,
            "timesteps": step,
            "mean_reward": value + i,
            "mean_reward_pi": 1.0,
            "value_bias_pct": 10.0,
            "run_seconds": 60.0,
        }
        for seed, value in enumerate(returns_by_seed)
        for i, step in enumerate(steps)
    ]
    path = tmp_path / f"{name}.csv"
    pd.DataFrame(rows).to_csv(path, index=False)
    return path


def test_agree_overlap_or_inside_the_reference_range():
    reference = {"returns": [100.0, 200.0, 300.0], "mean": (200.0, 100.0, 300.0)}
    assert fidelity.agree({"returns": [150.0], "mean": (150.0, 140.0, 160.0)}, reference) is True
    # CIs apart, but our mean inside the reference's seeds' range: agree
    narrow = {"returns": [100.0, 300.0], "mean": (200.0, 199.0, 201.0)}
    assert fidelity.agree({"returns": [250.0], "mean": (250.0, 249.0, 251.0)}, narrow) is True
    # apart and outside: differ
    assert fidelity.agree({"returns": [900.0], "mean": (900.0, 890.0, 910.0)}, reference) is False
    assert fidelity.agree({"returns": []}, reference) is None


def test_publish_writes_one_table_the_figure_and_the_verdicts(tmp_path):
    paths = [
        _table(tmp_path, "ours1", "tdmpcpc2", [100.0, 120.0, 140.0]),
        _table(tmp_path, "ours2", "tdmpc2", [400.0, 420.0, 440.0]),
        _table(tmp_path, "ref1", "reference_tdmpcpc2", [110.0, 130.0]),
        _table(tmp_path, "ref2", "reference_tdmpc2", [900.0, 950.0], steps=(25000,)),  # a run cut at 25k
    ]
    page = fidelity.publish("quadruped-walk", paths, tmp_path / "out", [25000, 50000], reps=200)
    table = pd.read_csv(tmp_path / "out" / "evaluations.csv")
    assert set(table["algo"]) == {"tdmpcpc2", "tdmpc2", "reference_tdmpcpc2", "reference_tdmpc2"}
    assert len(table) == 3 * 2 + 3 * 2 + 2 * 2 + 2
    assert (tmp_path / "out" / "learning_curves.png").stat().st_size > 0
    assert "| TD-M(PC)² | 25000 | agree (provisional: fewer than 3 seeds) | 3 against 2 seeds |" in page
    assert "| TD-MPC2 | 25000 | **differ** (provisional: fewer than 3 seeds) | 3 against 2 seeds |" in page
    assert "| TD-MPC2 | 50000 | not yet measurable | 3 against 0 seeds |" in page
    assert "| 25000 | `tdmpcpc2` | 3 | 100.0, 120.0, 140.0 | 120.0 [" in page


def test_a_variant_arm_is_compared_with_the_reference_of_its_algorithm(tmp_path):
    paths = [
        _table(tmp_path, "ours", "tdmpc2", [400.0, 420.0, 440.0]),
        _table(tmp_path, "variant", "tdmpc2_qdrop_always", [150.0, 160.0, 170.0]),
        _table(tmp_path, "ref", "reference_tdmpc2", [140.0, 150.0, 200.0]),
        _table(tmp_path, "other", "sac", [1.0, 2.0, 3.0]),  # no reference of its own: not compared
    ]
    page = fidelity.publish("quadruped-walk", paths, tmp_path / "out", [25000], reps=200)
    assert "| TD-MPC2 | 25000 | **differ** | 3 against 3 seeds |" in page
    assert "| TD-MPC2 (qdrop_always) | 25000 | agree | 3 against 3 seeds |" in page
    assert "| 25000 | `tdmpc2_qdrop_always` | 3 | 150.0, 160.0, 170.0 | 160.0 [" in page
    assert page.count("| 25000 | `reference_tdmpc2` |") == 2  # once at the step, once over the run
    assert "`sac`" not in page.split("Planner evaluation protocol per arm")[1].split("\n", 1)[1]
    pairs = fidelity.arm_pairs(pd.concat(pd.read_csv(path) for path in paths))
    assert [pair[0] for pair in pairs] == ["tdmpcpc2", "tdmpc2", "tdmpc2_qdrop_always"]


def test_a_run_given_twice_is_refused(tmp_path):
    path = _table(tmp_path, "ours", "tdmpcpc2", [100.0])
    with pytest.raises(ValueError, match="more than one input"):
        fidelity.load_tables([path, path])
    bad = tmp_path / "bad.csv"
    pd.DataFrame({"step": [1], "reward": [2]}).to_csv(bad, index=False)
    with pytest.raises(ValueError, match="not an evaluations.csv"):
        fidelity.load_tables([bad])


def test_notes_are_appended_and_kept_when_the_page_is_republished(tmp_path):
    paths = [_table(tmp_path, "ours", "tdmpcpc2", [100.0]), _table(tmp_path, "ref", "reference_tdmpcpc2", [110.0])]
    notes = tmp_path / "notes.md"
    notes.write_text("## How these runs were made\n\nWall time: 9.6 min.\n")
    for _ in range(2):  # publishing again rewrites the table and keeps the notes, once
        fidelity.main(
            [
                "--env",
                "quadruped-walk",
                "--evaluations",
                *map(str, paths),
                "--out",
                str(tmp_path / "out"),
                "--notes",
                str(notes),
                "--bootstrap-reps",
                "50",
            ]
        )
    page = (tmp_path / "out" / "results.md").read_text()
    assert page.count("## How these runs were made") == 1
    assert page.endswith("Wall time: 9.6 min.\n")
    assert page.index("Verdict") < page.index("## How these runs were made")


def test_over_the_run_averages_each_seeds_evaluations_up_to_the_step(tmp_path):
    paths = [
        _table(tmp_path, "ours", "tdmpcpc2", [100.0, 200.0], steps=(5000, 10000, 15000)),
        _table(tmp_path, "ref", "reference_tdmpcpc2", [150.0], steps=(5000, 10000)),  # stopped at 10k
    ]
    table = fidelity.load_tables(paths)
    means = fidelity.over_the_run(table, "tdmpcpc2", 10000)
    # seed 0: 100 at 5k, 101 at 10k (the 15k row is after the step); seed 1: 200, 201
    assert means["mean_reward"].tolist() == [100.5, 200.5] and means["seed"].tolist() == [0, 1]
    assert fidelity.over_the_run(table, "reference_tdmpcpc2", 15000).empty  # no seed reached 15k
    page = fidelity.markdown("quadruped-walk", table, [10000], reps=50)
    assert "| 10000 | `tdmpcpc2` | 2 | 100.5, 200.5 | 150.5 [" in page
    assert (
        "| 10000 | `reference_tdmpcpc2` | 1 | 150.5 | 150.5 [150.5, 150.5] | 1.0 | 1.0 [1.0, 1.0] | +10.0 |  |" in page
    )
    # planner returns: ours' mean inside the reference's range (one seed, 150.5): agree; pi's equal (1.0): agree
    assert "| 10000 | `tdmpcpc2` | 2 | 100.5, 200.5 | 150.5 [" in page and "| agree, agree |" in page


def test_the_notes_start_after_a_blank_line(tmp_path):
    paths = [_table(tmp_path, "ours", "tdmpcpc2", [100.0]), _table(tmp_path, "ref", "reference_tdmpcpc2", [110.0])]
    notes = tmp_path / "notes.md"
    notes.write_text("## How\n")
    page = fidelity.publish("quadruped-walk", paths, tmp_path / "out", [25000], reps=50, notes=notes)
    assert "|\n\n## How\n" in page


def test_our_arms_under_both_protocols_are_compared_one_protocol_at_a_time(tmp_path):
    fixed = pd.read_csv(_table(tmp_path, "fixed", "tdmpcpc2", [100.0, 120.0, 140.0])).assign(protocol="fixed")
    paper = pd.read_csv(_table(tmp_path, "paper", "tdmpcpc2", [500.0, 520.0, 540.0])).assign(protocol="paper")
    (tmp_path / "fixed.csv").write_text(fixed.to_csv(index=False))
    (tmp_path / "paper.csv").write_text(paper.to_csv(index=False))
    paths = [tmp_path / "fixed.csv", tmp_path / "paper.csv", _table(tmp_path, "ref", "reference_tdmpcpc2", [510.0])]
    with pytest.raises(ValueError, match=r"tdmpcpc2 has evaluations under more than one protocol \(fixed, paper\)"):
        fidelity.publish("quadruped-walk", paths, tmp_path / "out", [25000], reps=100)
    page = fidelity.publish("quadruped-walk", paths, tmp_path / "out", [25000], reps=100, protocol="paper")
    assert "| 25000 | `tdmpcpc2` | 3 | 500.0, 520.0, 540.0 |" in page and "100.0, 120.0" not in page
    assert "`tdmpcpc2` paper" in page
    assert len(pd.read_csv(tmp_path / "out" / "evaluations.csv")) == 2 * 3 * 2 + 2  # every row of every input
    with pytest.raises(ValueError, match="no evaluations of tdmpcpc2 under protocol fixed"):
        fidelity.publish("quadruped-walk", paths[1:], tmp_path / "out", [25000], reps=100, protocol="fixed")
    # an arm run under one protocol only is left out of the other's page, not a reason to refuse it
    variant = pd.read_csv(_table(tmp_path, "v", "tdmpcpc2_s10", [1.0, 2.0, 3.0])).assign(protocol="paper")
    (tmp_path / "variant.csv").write_text(variant.to_csv(index=False))
    page = fidelity.publish(
        "quadruped-walk", [*paths, tmp_path / "variant.csv"], tmp_path / "out", [25000], reps=100, protocol="fixed"
    )
    assert "| 25000 | `tdmpcpc2` | 3 | 100.0, 120.0, 140.0 |" in page and "`tdmpcpc2_s10` |" not in page
