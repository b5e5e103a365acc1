"""The rl-zoo3 workflow: our configs, train / enjoy / optimize through rl-zoo3's own scripts."""

import argparse
import inspect
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import optuna
import pytest
import yaml
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_tdmpc_pc2 import TDMPC2, TDMPCPC2
from sb3_tdmpc_pc2.zoo import CONFIG_DIR, main, register, with_default_config

pytest.importorskip("rl_zoo3")
from rl_zoo3.exp_manager import ExperimentManager  # noqa: E402
from rl_zoo3.utils import ALGOS  # noqa: E402

ENV = "cartpole-balance"  # a DMControl ID: 5-d observations, 1-d actions, 500 steps
TINY = [
    "learning_starts:100",
    "pretrain_steps:10",
    "batch_size:16",
    "buffer_size:2000",
    "num_samples:16",
    "num_elites:4",
    "num_pi_trajs:2",
    "iterations:2",
    "policy_kwargs:dict(latent_dim=16,mlp_dim=32,enc_dim=32,num_q=2)",
]
COMMON = ["--seed", "0", "--num-threads", "1", "--verbose", "0"]
ALGO_NAMES = ("tdmpcpc2", "tdmpc2", "sac", "ppo")
H1HAND = [
    "h1hand-stand",
    "h1hand-walk",
    "h1hand-run",
    "h1hand-reach",
    "h1hand-hurdle",
    "h1hand-crawl",
    "h1hand-maze",
    "h1hand-sit_simple",
    "h1hand-sit_hard",
    "h1hand-balance_simple",
    "h1hand-balance_hard",
    "h1hand-stair",
    "h1hand-slide",
    "h1hand-pole",
]


def load_config(algo):
    return yaml.safe_load((CONFIG_DIR / f"{algo}.yml").read_text())


def test_configs_cover_every_registered_env():
    import envs

    for algo in ALGO_NAMES:
        entries = set(load_config(algo)) - {"default"}
        assert set(envs.list_envs()) | set(H1HAND) <= entries, algo
    assert load_config("tdmpcpc2")["h1hand-run"]["n_timesteps"] == 2e6
    assert load_config("tdmpcpc2")["dog-trot"]["prior_coef"] == 1.0
    assert load_config("tdmpc2")["dog-trot"]["prior_coef"] == 0.0
    assert "<<: *default" in (CONFIG_DIR / "sac.yml").read_text()  # entries share one anchor


def test_default_config_unless_given(monkeypatch):
    assert with_default_config(["--algo", "sac", "--env", ENV])[-2:] == ["--conf-file", str(CONFIG_DIR / "sac.yml")]
    given = ["--algo", "sac", "-conf", str(CONFIG_DIR / "sac.yml")]
    assert with_default_config(given) == given
    with pytest.raises(SystemExit, match="x.yml: no such file. Looked in"):  # found nowhere: the places looked
        with_default_config(["--algo", "sac", "-conf", "x.yml"])
    assert with_default_config(["--algo", "a2c"]) == ["--algo", "a2c"]  # no file of ours: rl-zoo3's default
    monkeypatch.setattr("sb3_tdmpc_pc2.zoo.CONFIG_DIR", Path("/nonexistent"))
    with pytest.raises(SystemExit, match="SB3_TDMPC_ZOO_CONFIGS"):
        with_default_config(["--algo=tdmpcpc2"])
    register()
    assert ALGOS["tdmpcpc2"] is TDMPCPC2 and ALGOS["tdmpc2"] is TDMPC2


@pytest.fixture(scope="module")
def vec_envs():
    cache = {}

    def get(env_id):
        if env_id not in cache:
            cache[env_id] = DummyVecEnv([lambda: gym.make(env_id)])
        return cache[env_id]

    yield get
    for env in cache.values():
        env.close()


ENTRIES = [
    pytest.param(
        algo,
        env_id,
        marks=()
        if env_id in gym.registry
        else pytest.mark.skip(reason=f"{env_id} is not registered yet (the h1hand suite is built elsewhere)"),
        id=f"{algo}-{env_id}",
    )
    for algo in ALGO_NAMES
    for env_id in load_config(algo)
    if env_id != "default"
]


@pytest.mark.parametrize("algo, env_id", ENTRIES)
def test_every_entry_constructs(algo, env_id, vec_envs, tmp_path):
    """Each entry goes through rl-zoo3's preprocessing and builds its model (one env per ID, shared)."""
    register()
    manager = ExperimentManager(
        argparse.Namespace(), algo, env_id, str(tmp_path), config=str(CONFIG_DIR / f"{algo}.yml")
    )
    hyperparams, _ = manager.read_hyperparameters()
    hyperparams, *_ = manager._preprocess_hyperparams(hyperparams)
    model = ALGOS[algo](env=vec_envs(env_id), **hyperparams)
    demo = env_id == "Pendulum-v1" and algo in ("sac", "ppo")
    assert model.learning_rate(1.0) == pytest.approx(1e-3 if demo else 3e-4)
    if algo.startswith("tdmpc"):
        assert model.policy.size.latent_dim == (64 if env_id == "Pendulum-v1" else 512)  # the CPU demo / 5M
        assert model.prior_coef == (1.0 if algo == "tdmpcpc2" else 0.0)


def test_train_and_enjoy_tdmpcpc2_with_value_bias_callback(tmp_path, capsys):
    logs = tmp_path / "logs"
    value_bias = f"dict(eval_freq=250, n_eval_episodes=1, log_path='{tmp_path}')"
    callback = f"callback:[{{'sb3_tdmpc_pc2.callbacks.ValueBiasCallback': {value_bias}}}]"
    main(
        [
            "train",
            "--algo",
            "tdmpcpc2",
            "--env",
            ENV,
            "-n",
            "300",
            "-f",
            str(logs),
            "--eval-freq",
            "250",
            "--eval-episodes",
            "1",
            "--save-freq",
            "200",
            *COMMON,
            "--hyperparams",
            *TINY,
            callback,
        ]
    )
    run = logs / "tdmpcpc2" / f"{ENV}_1"
    for name in [
        f"{ENV}.zip",
        "best_model.zip",
        "evaluations.npz",
        "rl_model_200_steps.zip",
        "0.monitor.csv",
        f"{ENV}/config.yml",
        f"{ENV}/args.yml",
        f"{ENV}/command.txt",
    ]:
        assert (run / name).is_file(), name
    config = yaml.load((run / ENV / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert dict(config)["scale_threshold"] == 2.0 and dict(config)["num_samples"] == 16  # ours + the overrides
    np.testing.assert_array_equal(np.load(run / "evaluations.npz")["timesteps"], [250])
    np.testing.assert_array_equal(np.load(tmp_path / "value_bias.npz")["timesteps"], [250])
    model = TDMPCPC2.load(run / f"{ENV}.zip")
    assert model.num_timesteps == 300 and model.policy.size.latent_dim == 16

    capsys.readouterr()
    main(
        [
            "enjoy",
            "--algo",
            "tdmpcpc2",
            "--env",
            ENV,
            "-f",
            str(logs),
            "-n",
            "505",
            "--no-render",
            "--deterministic",
            "--num-threads",
            "1",
            "--reward-log",
            str(tmp_path / "enjoy"),
        ]
    )
    assert f"tdmpcpc2/{ENV}_1/{ENV}.zip" in capsys.readouterr().out
    episodes = (tmp_path / "enjoy" / "0.monitor.csv").read_text().splitlines()[2:]
    assert len(episodes) == 1 and episodes[0].split(",")[1] == "500"  # one full episode of the loaded agent

    pytest.importorskip("moviepy")
    from tests.test_envs_dmc import gl_backend_error

    if gl_backend_error() is not None:
        pytest.skip(gl_backend_error())
    main(
        [
            "record_video",
            "--algo",
            "tdmpcpc2",
            "--env",
            ENV,
            "-f",
            str(logs),
            "-n",
            "20",
            "--deterministic",
            "--num-threads",
            "1",
            "-o",
            str(tmp_path / "video"),
        ]
    )
    assert len(list((tmp_path / "video").glob(f"final-model-tdmpcpc2-{ENV}-step-0-to-step-20.mp4"))) == 1


def test_train_sac_from_our_config_through_the_module_entry_point(tmp_path):
    logs = tmp_path / "logs"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "sb3_tdmpc_pc2.zoo",
            "train",
            "--algo",
            "sac",
            "--env",
            ENV,
            "-n",
            "300",
            "-f",
            str(logs),
            "--eval-freq",
            "-1",
            *COMMON,
            "--hyperparams",
            "learning_starts:100",
            "batch_size:32",
        ],
        check=True,
        cwd=Path(__file__).parents[1],
        capture_output=True,
    )
    run = logs / "sac" / f"{ENV}_1"
    assert (run / f"{ENV}.zip").is_file() and (run / "0.monitor.csv").is_file()
    config = dict(yaml.load((run / ENV / "config.yml").read_text(), Loader=yaml.UnsafeLoader))
    assert config["tau"] == 0.005 and config["buffer_size"] == 1_000_000 and config["batch_size"] == 32


def test_optimize_two_trials_on_sqlite(tmp_path, capsys):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    main(
        [
            "train",
            "--algo",
            "tdmpcpc2",
            "--env",
            "Pendulum-v1",
            "-n",
            "250",
            "-f",
            str(tmp_path / "logs"),
            "--optimize",
            "--n-trials",
            "2",
            "--n-evaluations",
            "1",
            "--eval-episodes",
            "1",
            "--no-optim-plots",
            "--storage",
            storage,
            "--study-name",
            "tiny",
            "--sampler",
            "random",
            "--pruner",
            "none",
            *COMMON,
            "--hyperparams",
            *TINY,
        ]
    )
    study = optuna.load_study(study_name="tiny", storage=storage)
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(complete) == 2 and all(np.isfinite(t.value) and t.value < 0 for t in complete)
    assert {"learning_rate", "prior_coef", "scale_threshold", "horizon", "num_samples"} <= set(complete[0].params)
    # The best trial's report lists the whole configuration: params, then the fixed and derived values (issue 20).
    best = study.best_trial
    report_lines = capsys.readouterr().out.split("Best trial:")[1].splitlines()
    for key, value in {
        "num_elites": best.params["num_samples"] // 8,
        "num_pi_trajs": best.params["num_samples"] * 3 // 64,
        "buffer_size": 2000,
        "pretrain_steps": 10,
        "iterations": 2,
        "n_envs": 1,
        "n_timesteps": 250,
        "num_samples": best.params["num_samples"],
    }.items():
        assert f"    {key}: {value}" in report_lines, key
    assert best.user_attrs["policy_kwargs"] == {"latent_dim": 16, "mlp_dim": 32, "enc_dim": 32, "num_q": 2}
    assert not set(best.user_attrs) & set(best.params)
    report = list((tmp_path / "logs" / "tdmpcpc2").glob("report_Pendulum-v1_*.csv"))
    assert len(report) == 1

    # Train with a stored trial's parameters (rl-zoo3 converts them back with our converter).
    population = [arg for arg in TINY if arg.split(":")[0] not in ("num_samples", "num_elites", "num_pi_trajs")]
    main(
        [
            "train",
            "--algo",
            "tdmpcpc2",
            "--env",
            "Pendulum-v1",
            "-n",
            "120",
            "-f",
            str(tmp_path / "logs"),
            "--eval-freq",
            "-1",
            "--storage",
            storage,
            "--study-name",
            "tiny",
            "--trial-id",
            "1",
            *COMMON,
            "--hyperparams",
            *population,
        ]
    )
    config = dict(
        yaml.load(
            next((tmp_path / "logs").glob("tdmpcpc2/Pendulum-v1_*/Pendulum-v1/config.yml")).read_text(),
            Loader=yaml.UnsafeLoader,
        )
    )
    trial = study.trials[1].params
    assert config["num_samples"] == trial["num_samples"] and config["num_elites"] == trial["num_samples"] // 8
    assert config["prior_coef"] == pytest.approx(trial["prior_coef"])


def test_sampler_keeps_the_population_consistent():
    from sb3_tdmpc_pc2.zoo import sample_tdmpc_params

    for trial_number in range(5):
        trial = optuna.trial.FixedTrial(
            {
                "num_samples": [128, 256, 512][trial_number % 3],
                "learning_rate": 3e-4,
                "prior_coef": 1.0,
                "scale_threshold": 2.0,
                "entropy_coef": 1e-4,
                "horizon": 3,
                "batch_size": 256,
            }
        )
        params = sample_tdmpc_params(trial, 1, 1, {})
        assert 1 <= params["num_elites"] <= params["num_samples"] and params["num_pi_trajs"] < params["num_samples"]
        assert set(params) <= set(inspect.signature(TDMPCPC2).parameters)
    assert (
        sample_tdmpc_params(optuna.trial.FixedTrial({**trial.params, "num_samples": 512}), 1, 1, {})["num_elites"] == 64
    )


def test_train_with_subprocess_envs(tmp_path):
    """``--vec-env subproc`` on a DMControl ID (whose spec has no time limit: it is read through the workers)."""
    logs = tmp_path / "logs"
    main(
        [
            "train",
            "--algo",
            "tdmpcpc2",
            "--env",
            ENV,
            "-n",
            "300",
            "-f",
            str(logs),
            "--eval-freq",
            "-1",
            "--vec-env",
            "subproc",
            *COMMON,
            "--hyperparams",
            *TINY,
            "n_envs:2",
        ]
    )
    model = TDMPCPC2.load(logs / "tdmpcpc2" / f"{ENV}_1" / f"{ENV}.zip")
    assert model.num_timesteps == 300 and model.n_envs == 2 and model.gamma == pytest.approx(0.99)


def test_continue_training_a_model_saved_without_its_replay_buffer(tmp_path):
    logs = tmp_path / "logs"
    args = ["--algo", "tdmpcpc2", "--env", ENV, "-f", str(logs), "--eval-freq", "-1", *COMMON, "--hyperparams", *TINY]
    main(["train", "-n", "150", *args])
    first = logs / "tdmpcpc2" / f"{ENV}_1" / f"{ENV}.zip"
    assert not (first.parent / "replay_buffer.pkl").exists()
    # rl-zoo3 restarts the step count; learning_starts:0 continues with the planner at once, on an empty buffer.
    main(["train", "-n", "100", "--trained-agent", str(first), *args, "learning_starts:0"])
    model = TDMPCPC2.load(logs / "tdmpcpc2" / f"{ENV}_2" / f"{ENV}.zip")
    # Updates waited for horizon + batch_size = 3 + 16 steps, then one per step: no second burst.
    assert model.num_timesteps == 100 and model._n_updates == TDMPCPC2.load(first)._n_updates + 100 - 18


def test_num_threads_is_taken_off_for_record_video():
    from sb3_tdmpc_pc2.zoo import pop_num_threads

    assert pop_num_threads(["--env", ENV, "--num-threads", "2", "-n", "5"]) == (["--env", ENV, "-n", "5"], 2)
    assert pop_num_threads(["--env", ENV]) == (["--env", ENV], None)


def test_help_lists_the_subcommands(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    for script in ("train", "enjoy", "record_video"):
        assert f"\n  {script} " in out
    with pytest.raises(SystemExit, match="subcommands:"):
        main([])


def test_enjoy_without_a_display_does_not_render(tmp_path, monkeypatch, capsys):
    logs = tmp_path / "logs"
    main(
        [
            "train",
            "--algo",
            "tdmpcpc2",
            "--env",
            ENV,
            "-n",
            "110",
            "-f",
            str(logs),
            "--eval-freq",
            "-1",
            *COMMON,
            "--hyperparams",
            *TINY,
        ]
    )
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    capsys.readouterr()
    # as in README
    main(["enjoy", "--algo", "tdmpcpc2", "--env", ENV, "-f", str(logs), "-n", "5", "--num-threads", "1"])
    assert "No display: running without rendering (--no-render)" in capsys.readouterr().out


def test_a_misspelt_config_key_is_named_without_a_traceback(tmp_path):
    conf = tmp_path / "tdmpcpc2.yml"
    conf.write_text("Pendulum-v1:\n  policy: TDMPCPolicy\n  n_timesteps: 100\n  prior_cof: 0.5\n")
    with pytest.raises(SystemExit) as exit_info:
        main(
            [
                "train",
                "--algo",
                "tdmpcpc2",
                "--env",
                "Pendulum-v1",
                "--conf-file",
                str(conf),
                "-f",
                str(tmp_path),
                "--eval-freq",
                "-1",
                *COMMON,
            ]
        )
    assert str(exit_info.value) == (
        "zoo: error: TDMPCPC2 got an unknown keyword 'prior_cof'. Did you mean 'prior_coef' or 'reward_coef'? "
        f"Fix the key in the Pendulum-v1 entry of {conf}."
    )
