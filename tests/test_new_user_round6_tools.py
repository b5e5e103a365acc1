"""Issue 44, the newcomer's sixth round, the command-line tools: the zoo's ``--trial-id 0``, damaged evaluation
tables, ``fidelity``'s errors and console script, the published curves of a wheel install, and the tools' wording."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

# ------------------------------------------------------------------ 1: zoo train --trial-id 0


def _study(storage: str, name: str) -> None:
    """A study of two finished trials (no training): trial 0 and trial 1, each with its own parameters."""
    import optuna

    study = optuna.create_study(storage=storage, study_name=name, direction="maximize")
    distributions = {
        "prior_coef": optuna.distributions.FloatDistribution(0.1, 10.0, log=True),
        "num_samples": optuna.distributions.CategoricalDistribution([128, 256, 512]),
    }
    trials = [(2.0, {"prior_coef": 7.5, "num_samples": 128}), (1.0, {"prior_coef": 0.2, "num_samples": 512})]
    for value, params in trials:
        study.add_trial(optuna.trial.create_trial(params=params, distributions=distributions, value=value))


def _hyperparameters(tmp_path: Path, trial_id: int | None, **custom: object) -> dict:
    pytest.importorskip("rl_zoo3")
    from rl_zoo3.exp_manager import ExperimentManager

    from sb3_tdmpc_pc2.zoo import CONFIG_DIR, register

    register()
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    if not (tmp_path / "study.db").exists():
        _study(storage, "small")
    manager = ExperimentManager(
        argparse.Namespace(),
        "tdmpcpc2",
        "Pendulum-v1",
        str(tmp_path / "logs"),
        hyperparams=custom or None,
        storage=storage,
        study_name="small",
        trial_id=trial_id,
        config=str(CONFIG_DIR / "tdmpcpc2.yml"),
    )
    return manager.read_hyperparameters()[0]


def test_zoo_trial_id_0_applies_that_trials_parameters(tmp_path: Path) -> None:
    config = _hyperparameters(tmp_path, None)
    assert config["prior_coef"] != 7.5 and config["num_samples"] != 128
    first = _hyperparameters(tmp_path, 0)  # rl-zoo3 alone tests the id for truth: the config's values
    assert first["prior_coef"] == 7.5 and first["num_samples"] == 128 and first["num_elites"] == 16
    assert _hyperparameters(tmp_path, 1)["prior_coef"] == 0.2  # other ids as before
    # --hyperparams still come last, as for any other trial
    assert _hyperparameters(tmp_path, 0, prior_coef=3.0)["prior_coef"] == 3.0


# ------------------------------------------------------------------ 3: aggregate on a damaged evaluations.csv
TABLE = "algo,seed,timesteps,mean_reward,run_seconds,protocol\n" + "".join(
    f"{algo},{seed},{step},{10 * seed + step / 10 + offset},12.5,fixed\n"
    for algo, offset in (("x", 5), ("y", 0))
    for seed in range(2)
    for step in (0, 100)
)


def _aggregate(runs_dir: Path, *extra: str) -> str:
    pytest.importorskip("rliable")
    from sb3_tdmpc_pc2.experiments.aggregate import main

    args = ["--tasks", "task-a", "--algos", "x", "y", "--seeds", "2", "--step", "100", "--runs-dir", str(runs_dir)]
    return main([*args, "--out", str(runs_dir / "out"), "--no-action-dims", "--bootstrap-reps", "20", *extra])


def _published(tmp_path: Path, text: str) -> Path:
    (tmp_path / "task-a").mkdir(parents=True, exist_ok=True)
    (tmp_path / "task-a" / "evaluations.csv").write_text(text)
    return tmp_path / "task-a" / "evaluations.csv"


@pytest.mark.parametrize(
    "damage, line, problem",
    [
        (lambda text: text[:-3], 9, r"protocol is 'fix', none of .*it is the last line and has no line end"),
        (lambda text: text[: text.rindex(",")], 9, r"5 fields where the header names 6 .*it is the last line"),
        (lambda text: text.replace("\ny,1,", "\ny,abc,", 1), 8, r"seed is 'abc', not an integer"),
        (lambda text: text.replace(",12.5,", ",twelve,", 1), 2, r"run_seconds is 'twelve', not a number"),
    ],
)
def test_a_damaged_table_is_named_with_its_line_and_fault(tmp_path: Path, damage, line: int, problem: str) -> None:
    path = _published(tmp_path, damage(TABLE))
    with pytest.raises(ValueError, match=rf"^{path}, line {line}: {problem}") as raised:
        _aggregate(tmp_path)
    # not a task left out for another reason: no advice about --runs-dir or --step, no protocol mix
    assert "--runs-dir" not in str(raised.value) and "--step" not in str(raised.value)
    assert "protocol (" not in str(raised.value)


def test_an_empty_table_is_named(tmp_path: Path) -> None:
    path = _published(tmp_path, "")
    with pytest.raises(ValueError, match=rf"^{path} is empty \(not even its header line"):
        _aggregate(tmp_path)


def test_a_runs_own_damaged_table_is_named_too(tmp_path: Path) -> None:
    from sb3_tdmpc_pc2.experiments.evaluations import load_runs

    run = tmp_path / "runs" / "x" / "seed_0"
    run.mkdir(parents=True)
    (run / "run.json").write_text('{"attempts": [{"seconds": 1.0}], "done": true}')
    (run / "evaluations.csv").write_text("timesteps,mean_reward,protocol\n50,1.5,paper\n100,2")
    with pytest.raises(ValueError, match=rf"^{run / 'evaluations.csv'}, line 3: 2 fields where the header names 3"):
        load_runs(tmp_path, ["x"], [0])


def test_an_intact_table_reads_as_before_and_a_missing_seed_reads_once(tmp_path: Path) -> None:
    _published(tmp_path, TABLE)
    assert "| x | 0.020 [0.015, 0.025] |" in _aggregate(tmp_path)
    _published(tmp_path, "".join(line for line in TABLE.splitlines(True) if not line.startswith("y,1,")))
    with pytest.raises(ValueError, match=r"has no evaluations of y seed\(s\) \[1\]") as raised:
        _aggregate(tmp_path)
    assert ".." not in str(raised.value)


# ------------------------------------------------------------------ 5: fidelity's errors, its console script
def _both_protocols(tmp_path: Path) -> list[str]:
    rows = "".join(
        f"tdmpcpc2,{seed},25000,{100 + seed + (400 if protocol == 'paper' else 0)},60.0,{protocol}\n"
        for protocol in ("fixed", "paper")
        for seed in range(2)
    )
    ours, reference = tmp_path / "ours.csv", tmp_path / "reference.csv"
    ours.write_text("algo,seed,timesteps,mean_reward,run_seconds,protocol\n" + rows)
    reference.write_text("algo,seed,timesteps,mean_reward\nreference_tdmpcpc2,0,25000,510.0\n")
    return ["--env", "quadruped-walk", "--evaluations", str(ours), str(reference), "--out", str(tmp_path / "out")]


def test_fidelity_reports_a_bad_input_as_one_line(tmp_path: Path, monkeypatch, capsys) -> None:
    from sb3_tdmpc_pc2.experiments import fidelity

    args = [*_both_protocols(tmp_path), "--steps", "25000", "--bootstrap-reps", "20"]
    monkeypatch.setattr("sys.argv", ["tdmpcpc2-fidelity", *args])
    with pytest.raises(SystemExit) as stopped:
        fidelity.cli()
    message = str(stopped.value.code)
    assert message.startswith("fidelity: error: tdmpcpc2 has evaluations under more than one protocol (fixed, paper)")
    assert "--protocol fixed or --protocol paper" in message and "Traceback" not in message
    monkeypatch.setattr("sys.argv", ["tdmpcpc2-fidelity", *args, "--protocol", "paper"])
    fidelity.cli()  # with --protocol: the page
    assert "| 25000 | `tdmpcpc2` | 2 | 500.0, 501.0 |" in capsys.readouterr().out
    monkeypatch.setattr("sys.argv", ["tdmpcpc2-fidelity", *args[:3], str(tmp_path / "none.csv"), *args[5:]])
    with pytest.raises(SystemExit, match=r"^fidelity: error: --evaluations .*none.csv: no such file"):
        fidelity.cli()


def test_fidelity_is_a_console_script_beside_compare_and_aggregate() -> None:
    from test_cli_help import console_scripts

    scripts = console_scripts()
    assert scripts["tdmpcpc2-fidelity"] == "sb3_tdmpc_pc2.experiments.fidelity:cli"
    assert {"tdmpcpc2-compare", "tdmpcpc2-aggregate"} <= set(scripts)


# ------------------------------------------------------------------ 6: --reference results/reference, installed
def test_reference_results_reference_resolves_to_the_installed_copy(tmp_path: Path, monkeypatch) -> None:
    """Outside the clone, ``--reference results/reference`` (README, docs/compare.md) reads the curves a wheel
    installs under ``<prefix>/share/sb3_tdmpc_pc2/results/reference``; a folder that exists is used as given."""
    from sb3_tdmpc_pc2.config_files import INSTALLED_REFERENCE
    from sb3_tdmpc_pc2.experiments.compare import main as compare

    prefix, elsewhere = tmp_path / "prefix", tmp_path / "elsewhere"
    installed = prefix / INSTALLED_REFERENCE / "tdmpc2"
    installed.mkdir(parents=True)
    (installed / "task-a.csv").write_text("step,reward,seed\n100,40.0,0\n100,60.0,1\n")
    (installed / "cartpole-swingup.csv").write_text("step,reward,seed\n100,1.0,0\n")
    _published(elsewhere, TABLE)
    monkeypatch.setattr("sys.prefix", str(prefix))
    monkeypatch.chdir(elsewhere)
    report = _aggregate(elsewhere, "--reference", "results/reference")
    assert "| tdmpc2 (published, 2 runs) | 0.050 | 0.050 | 1 |" in report  # the installed curve's mean, 50
    reference_flag = ["--reference", "results/reference/"]  # as the README writes it
    with pytest.raises(ValueError, match="--algos nonexistent: no config"):  # past the --reference check
        compare(["--env", "cartpole-swingup", "--algos", "nonexistent", "--timesteps", "100", *reference_flag])
    (elsewhere / "results" / "reference" / "tdmpc2").mkdir(parents=True)  # a folder there is used as given
    (elsewhere / "results" / "reference" / "tdmpc2" / "task-a.csv").write_text("step,reward,seed\n100,20.0,0\n")
    assert "| tdmpc2 (published, 1 run) | 0.020 |" in _aggregate(elsewhere, "--reference", "results/reference")


# ------------------------------------------------------------------ 9: wording
def test_the_grid_line_counts_one_pack_as_a_pack(tmp_path: Path, monkeypatch, capsys) -> None:
    from sb3_tdmpc_pc2.experiments import backends

    monkeypatch.setattr(backends, "_run_grid", lambda *args: None)
    runs = [str(tmp_path / "runs" / "tdmpcpc2" / f"seed_{seed}") for seed in range(3)]
    backends.run_grid([runs[:2]], backend="local")
    assert "compare: 2 runs, 2 of them in 1 pack on a local process pool;" in capsys.readouterr().out
    backends.run_grid([runs[:2], runs[2]], backend="local")
    assert "compare: 3 runs, 2 of them in 1 pack on" in capsys.readouterr().out
    backends.run_grid([runs[:2], runs[1:]], backend="local")
    assert "compare: 4 runs, 4 of them in 2 packs on" in capsys.readouterr().out
    backends.run_grid([runs[0]], backend="local")
    assert "compare: 1 run on a local process pool;" in capsys.readouterr().out


def _specs(tmp_path: Path, seeds: int) -> list:
    from sb3_tdmpc_pc2.experiments.run import RunSpec

    settings = dict(timesteps=300, config="c.yml", hyperparams={}, eval_freq=100, eval_episodes=1, save_freq=100)
    return [
        RunSpec("tdmpcpc2", "tdmpcpc2", "Pendulum-v1", seed, run_dir=str(tmp_path / f"seed_{seed}"), **settings)
        for seed in range(seeds)
    ]


@pytest.mark.parametrize(
    "seeds, pack, said",
    [
        (2, 3, "compare: --pack 3: tdmpcpc2 has 2 runs to run, so one pack of 2"),
        (5, 3, "compare: --pack 3: tdmpcpc2 has 5 runs to run, so packs of 3 + 2"),
        (4, 3, "compare: --pack 3: tdmpcpc2 has 4 runs to run, so packs of 3 + 1 (the last run alone)"),
        (1, 2, "compare: --pack 2: tdmpcpc2 has 1 run to run, so it runs alone"),
        (4, 2, None),  # every pack full: nothing to say
    ],
)
def test_packs_smaller_than_pack_are_said(tmp_path: Path, capsys, seeds: int, pack: int, said: str | None) -> None:
    from sb3_tdmpc_pc2.experiments.compare import pack_runs

    specs = _specs(tmp_path, seeds)
    jobs = pack_runs(specs, [spec.run_dir for spec in specs], pack)
    assert sum(1 if isinstance(job, str) else len(job) for job in jobs) == seeds
    out = capsys.readouterr().out
    assert (said in out.splitlines()) if said is not None else out == ""


def test_the_iqm_note_says_what_the_iqm_is_for_the_seeds_present(tmp_path: Path) -> None:
    import numpy as np
    from rliable import metrics

    from sb3_tdmpc_pc2.experiments.aggregate import iqm_note

    for seeds in range(1, 10):
        returns = np.arange(seeds, dtype=float) ** 2
        note, iqm = iqm_note(seeds), float(metrics.aggregate_iqm(returns))
        assert note.startswith(f"with {seeds} seed{'s' if seeds > 1 else ''} the IQM is ")
        if note.endswith("is the mean") or note.endswith("is its return"):
            assert iqm == pytest.approx(returns.mean())
        else:
            kept = int(note.split("the middle ")[1].split()[0])
            trim = (seeds - kept) // 2
            assert kept < seeds and iqm == pytest.approx(returns[trim : seeds - trim].mean())
    _published(tmp_path, TABLE)  # 2 seeds
    report = _aggregate(tmp_path)
    assert "(IQM over seeds; with 2 seeds the IQM is the mean)" in report and "3 seeds" not in report
    assert "2 seeds per task" in report


@pytest.mark.parametrize("tool", ["compare", "aggregate", "fidelity"])
def test_a_tools_help_names_the_command_that_was_run(tool: str, monkeypatch, capsys) -> None:
    import importlib

    module = importlib.import_module(f"sb3_tdmpc_pc2.experiments.{tool}")
    for argv0, name in (
        (f"/venv/bin/tdmpcpc2-{tool}", f"tdmpcpc2-{tool}"),
        (module.__file__, f"python -m sb3_tdmpc_pc2.experiments.{tool}"),  # what python -m sets
    ):
        monkeypatch.setattr("sys.argv", [argv0, "--help"])
        with pytest.raises(SystemExit):
            module.parse_args(["--help"])
        assert capsys.readouterr().out.startswith(f"usage: {name} ")


def test_the_grid_repeats_the_compile_and_burst_lines_of_each_process(tmp_path: Path) -> None:
    """``compare --pack`` said nothing for minutes while its process compiled and ran the burst: the lines ``learn``
    prints are repeated from the pack's log (once, though every seed prints them) and a run's own."""
    from sb3_tdmpc_pc2.experiments.backends import job_label, job_log
    from sb3_tdmpc_pc2.experiments.progress import ProgressReporter

    runs = [str(tmp_path / "runs" / "tdmpcpc2" / f"seed_{seed}") for seed in range(3)]
    for run in runs:
        Path(run).mkdir(parents=True)
    pack, alone = job_log(runs[:2]), job_log(runs[2])
    assert pack == tmp_path / "runs" / "tdmpcpc2" / "pack_seed_0-1.log" and alone == Path(runs[2]) / "stdout.log"
    pack.write_text("Compiled the planner in 9.0 s.\n")  # an earlier attempt's: not repeated
    lines: list[str] = []
    logs = {job_log(job): job_label(job) for job in (runs[:2], runs[2])}
    reporter = ProgressReporter(runs, write=lines.append, logs=logs)
    with pack.open("a") as log:
        log.write("Using cpu device\nCompiling the update (torch.compile): this call takes up to a few minutes\n")
        log.write("Pretraining burst: 1000 updates on the seed data before collection continues.\n" * 2)
        log.write("| train/ | q_loss | 1.0 |\nPretraining burst: 500/1000 updates, 3.1 updates/s, about 2m41s left\n")
        log.write("Pretraining burst: 500/1000 updates, 3.0 updates/s, about 2m47s left\nCompiled the upd")
    alone.write_text("Pretraining burst: 10/10 updates, 26.4 updates/s, done in 0m00s\n")
    reporter.poll()
    with pack.open("a") as log:
        log.write("ate in 95.2 s.\n")
    reporter.poll()
    packed = "compare: tdmpcpc2 pack of seed_0, seed_1: "
    assert lines == [
        packed + "Compiling the update (torch.compile): this call takes up to a few minutes",
        packed + "Pretraining burst: 1000 updates on the seed data before collection continues.",
        packed + "Pretraining burst: 500/1000 updates, 3.1 updates/s, about 2m41s left",
        "compare: tdmpcpc2 seed_2: Pretraining burst: 10/10 updates, 26.4 updates/s, done in 0m00s",
        packed + "Compiled the update in 95.2 s.",
    ]
