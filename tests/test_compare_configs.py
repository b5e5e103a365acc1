"""zoo_configs/cpu_small holds SAC and PPO beside the TD-MPC family, for every env it lists (issue 31)."""

import pytest

pytest.importorskip("rl_zoo3")


def _env_keys(config):
    from sb3_tdmpc_pc2.experiments.configs import _read_yaml

    return [key for key in _read_yaml(config) if key != "default"]


@pytest.mark.parametrize("algo", ["sac", "ppo"])
def test_cpu_small_has_sac_and_ppo_for_every_env_of_tdmpcpc2(algo, tmp_path):
    from sb3_tdmpc_pc2.experiments.configs import _entry, _read_yaml, resolve_algos
    from sb3_tdmpc_pc2.experiments.run import RunSpec, _hyperparams
    from sb3_tdmpc_pc2.zoo import CONFIG_DIR

    small = CONFIG_DIR / "cpu_small"
    resolved = resolve_algos(["tdmpcpc2", algo], small)  # `compare --conf-dir zoo_configs/cpu_small --algos ...`
    assert resolved[algo] == (algo, (small / f"{algo}.yml").resolve())
    budget = _read_yaml(small / "tdmpcpc2.yml")["default"]["n_timesteps"]
    assert _read_yaml(small / f"{algo}.yml")["default"]["n_timesteps"] == budget  # the same small budget
    env_ids = _env_keys(small / "tdmpcpc2.yml")
    assert len(env_ids) > 60 and _env_keys(small / f"{algo}.yml") == env_ids
    full = CONFIG_DIR / f"{algo}.yml"
    for env_id in env_ids:
        entry, paper = _entry(small / f"{algo}.yml", env_id), _entry(full, env_id)
        if paper["n_timesteps"] == _read_yaml(full)["default"]["n_timesteps"]:
            paper["n_timesteps"] = budget  # the default budget is the small one; an entry's own is kept
        assert entry == paper, env_id
    spec = RunSpec(
        algo, algo, "cartpole-swingup", 0, 1000, str(tmp_path / "run"), str(small / f"{algo}.yml"), {}, 1, 1, 1
    )
    hyperparams, n_envs, normalize = _hyperparams(spec)  # what the run builds: rl-zoo3 reads the file
    assert hyperparams["policy"] == "MlpPolicy" and n_envs == 1 and (normalize is not None) == (algo == "ppo")


def test_a_runs_model_is_verbose_unless_its_config_says_otherwise(tmp_path):
    """A compare run prints learn's compile and burst lines (which the grid repeats): verbose 1 unless the config
    sets it, as rl-zoo3's train does."""
    from sb3_tdmpc_pc2.experiments.run import RunSpec, _hyperparams
    from sb3_tdmpc_pc2.zoo import CONFIG_DIR

    quiet = tmp_path / "quiet.yml"
    quiet.write_text("cartpole-swingup:\n  policy: TDMPCPolicy\n  n_timesteps: 1000\n  verbose: 0\n")
    for config, verbose in ((CONFIG_DIR / "cpu_small" / "tdmpcpc2.yml", 1), (quiet, 0)):
        run_dir = tmp_path / f"run_{verbose}"
        spec = RunSpec("tdmpcpc2", "tdmpcpc2", "cartpole-swingup", 0, 1000, str(run_dir), str(config), {}, 1, 1, 1)
        assert _hyperparams(spec)[0]["verbose"] == verbose
