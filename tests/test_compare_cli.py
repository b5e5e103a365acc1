"""compare's command line on bad or unusual input: the checks that refuse before anything runs (issue 31)."""

import json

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


def _stored_run(tmp_path, **changes):
    """A finished run folder (spec.json, run.json) and a RunSpec for it with ``changes``."""
    from dataclasses import asdict, replace

    from sb3_tdmpc_pc2.experiments.run import RunSpec

    run_dir = tmp_path / "runs" / "sac" / "seed_0"
    run_dir.mkdir(parents=True)
    hyperparams = {"policy": "MlpPolicy", "batch_size": 32, "learning_starts": 100, "policy_kwargs": "dict(a=1)"}
    spec = RunSpec("sac", "sac", "Pendulum-v1", 0, 200, str(run_dir), "sac.yml", hyperparams, 20, 1, 20)
    (run_dir / "spec.json").write_text(json.dumps(asdict(spec)))
    (run_dir / "run.json").write_text(json.dumps({"attempts": [], "done": True, "steps": 200}))
    return replace(spec, **changes)


def test_the_refusal_names_only_the_settings_that_differ(tmp_path):
    from sb3_tdmpc_pc2.experiments.run import plan_run

    hyperparams = {"policy": "MlpPolicy", "batch_size": 64, "learning_starts": 100, "gamma": 0.9}
    with pytest.raises(ValueError) as error:
        plan_run(_stored_run(tmp_path, hyperparams=hyperparams, eval_episodes=2))
    message = str(error.value)
    assert (
        "other settings (hyperparams.batch_size: stored 32, now 64; hyperparams.gamma: not set before, now 0.9; "
        "hyperparams.policy_kwargs: stored 'dict(a=1)', now not set; eval_episodes: stored 1, now 2)"
    ) in message
    assert "MlpPolicy" not in message and "learning_starts" not in message  # the keys that agree are left out


@pytest.mark.parametrize(
    "env_id, hint",
    [
        ("cartpole-swingupp", "did you mean cartpole-swingup"),
        ("Pendulum", "did you mean Pendulum-v1"),
        ("no-such-thing-at-all", "python -c 'import envs; print(envs.list_envs())'"),
    ],
)
def test_an_unknown_env_id_is_named_with_a_suggestion(env_id, hint, tmp_path):
    from sb3_tdmpc_pc2.zoo import CONFIG_DIR

    args = ["--algos", "tdmpcpc2", "--timesteps", "100", "--out", str(tmp_path / "out")]
    with pytest.raises(ValueError, match=rf"--env {env_id}: no such environment ID") as error:
        main(["--env", env_id, *args, "--conf-dir", str(CONFIG_DIR / "cpu_small")])
    assert hint in str(error.value) and "has no entry" not in str(error.value)
    assert not (tmp_path / "out").exists()


def test_an_alias_reads_the_entry_of_its_env(tmp_path):
    """``h1hand-sit-simple`` is the registry's alias of ``h1hand-sit_simple``: the config's entry for that env is used
    (both for the settings check and for what rl-zoo3 builds), as for the shipped configs."""
    from sb3_tdmpc_pc2.experiments.configs import _entry
    from sb3_tdmpc_pc2.experiments.run import RunSpec, _hyperparams
    from sb3_tdmpc_pc2.zoo import CONFIG_DIR

    for name in ("tdmpcpc2", "tdmpc2", "awac"):
        for folder in (CONFIG_DIR, CONFIG_DIR / "cpu_small"):
            config = folder / f"{name}.yml"
            assert _entry(config, "h1hand-sit-simple") == _entry(config, "h1hand-sit_simple"), config
    config = tmp_path / "sac.yml"  # an entry that differs from the file's default
    config.write_text(
        "default: &default\n  policy: MlpPolicy\n  n_timesteps: 100\n  batch_size: 256\n"
        "h1hand-sit_simple:\n  <<: *default\n  batch_size: 32\n"
    )
    assert _entry(config, "h1hand-sit-simple")["batch_size"] == 32
    spec = RunSpec("sac", "sac", "h1hand-sit-simple", 0, 100, str(tmp_path / "run"), str(config), {}, 10, 1, 10)
    hyperparams, n_envs, normalize = _hyperparams(spec)
    assert hyperparams["batch_size"] == 32 and n_envs == 1 and normalize is None
    with pytest.raises(ValueError, match="has no entry for h1hand-walk: add one"):
        _entry(config, "h1hand-walk")  # a registered env that the file lacks, not an alias of one of its entries
