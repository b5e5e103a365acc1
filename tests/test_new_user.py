"""What a new user hits (issue #10): subprocess envs, continuing a loaded model, feedback, presets, errors."""

from __future__ import annotations

import copy
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import SubprocVecEnv

from sb3_tdmpc_pc2 import TDMPC2, TDMPCPC2
from sb3_tdmpc_pc2.__main__ import main as cli_main
from sb3_tdmpc_pc2.presets import PRESETS
from sb3_tdmpc_pc2.progress import BurstProgress
from tests.conftest import TINY_KWARGS
from tests.test_envs_dmc import gl_backend_error

#: The repository root (the folder that holds sb3_tdmpc_pc2/ and envs/).
ROOT = Path(__file__).resolve().parents[1]

#: Small enough for subprocess tests: the tests' tiny model with one MPPI iteration.
SUBPROC_KWARGS = {**copy.deepcopy(TINY_KWARGS), "iterations": 1}


@pytest.mark.parametrize(
    ("env_id", "discount"), [("cartpole-swingup", 0.99), ("h1hand-stand", 0.995), ("Pendulum-v1", 0.975)]
)
def test_subproc_vec_env_learns(env_id, discount):
    env = make_vec_env(env_id, n_envs=2, seed=0, vec_env_cls=SubprocVecEnv)
    try:
        model = TDMPCPC2(env, seed=0, **SUBPROC_KWARGS)
        assert model.gamma == pytest.approx(discount)  # the time limit read through the workers
        model.learn(300)
        assert model.num_timesteps == 300 and model.replay_buffer.size() == 150
        # the burst once 100 steps are in (at step 102: 2 envs), then one update per transition
        assert model._n_updates == 10 + (300 - 102)
    finally:
        env.close()


@pytest.mark.parametrize("steps", [50, 500])
def test_continue_a_loaded_model_without_its_replay_buffer(tmp_path, tiny_kwargs, steps, capsys):
    model = TDMPCPC2("Pendulum-v1", seed=0, **tiny_kwargs)
    model.learn(150)
    model.save(tmp_path / "model")
    loaded = TDMPCPC2.load(tmp_path / "model.zip", verbose=1)  # no replay buffer: rl-zoo3's --trained-agent
    loaded.set_env(make_vec_env("Pendulum-v1", seed=1))
    before = loaded._n_updates
    loaded.learn(steps, reset_num_timesteps=False)
    assert loaded.num_timesteps == 150 + steps
    # Updates wait until the buffer holds horizon + batch_size = 3 + 16 steps, then one per step: no second burst.
    assert loaded._n_updates == before + steps - 18
    assert capsys.readouterr().out.count("updates wait until it holds 19") == 1  # said once


def test_preset_with_explicit_overrides():
    model = TDMPCPC2("Pendulum-v1", preset="cpu-demo")
    demo = PRESETS["cpu-demo"]
    assert (
        (model.batch_size, model.num_samples, model.pretrain_steps)
        == (64, 64, 300)
        == tuple(demo[k] for k in ("batch_size", "num_samples", "pretrain_steps"))
    )
    assert model.policy.size.latent_dim == 32 and model.planner_config.iterations == 3
    # Explicit keywords win, even when equal to the constructor's default; policy_kwargs merge key by key.
    model = TDMPC2("Pendulum-v1", preset="cpu-demo", batch_size=256, policy_kwargs=dict(num_q=3))
    assert model.batch_size == 256 and model.prior_coef == 0.0 and model.num_samples == 64
    assert (model.policy.size.latent_dim, model.policy.size.num_q) == (32, 3)
    model = TDMPCPC2("Pendulum-v1", preset="cpu-demo", model_size=1)  # an explicit size replaces the preset's
    assert model.policy.size.latent_dim == 128 and model.num_samples == 64
    assert PRESETS["cpu-demo"] == demo and demo["policy_kwargs"]["latent_dim"] == 32  # the preset is not mutated
    with pytest.raises(ValueError, match="cpu-demo"):
        TDMPCPC2("Pendulum-v1", preset="gpu-demo")


def test_cli_tiny_is_the_cpu_demo_preset(tmp_path):
    cli_main(
        ["--tiny", "--timesteps", "50", "--eval-episodes", "1", "--no-progress-bar", "--save", str(tmp_path / "m")]
    )
    model = TDMPCPC2.load(tmp_path / "m.zip")
    assert model.num_samples == 64 and model.policy.size.latent_dim == 32 and model.pretrain_steps == 300


def test_learning_only_seed_steps_warns(tiny_kwargs):
    model = TDMPCPC2("Pendulum-v1", **tiny_kwargs)  # learning_starts=100
    with pytest.warns(UserWarning, match=r"within the seed phase \(learning_starts = 100") as record:
        model.learn(100)
    assert record[0].filename == __file__  # points at the caller's learn()
    assert model._n_updates == 0


def test_the_burst_reports_its_progress_and_logs_train_metrics(tmp_path, tiny_kwargs, capsys, monkeypatch):
    monkeypatch.setattr(BurstProgress, "min_interval", 0.0)
    model = TDMPCPC2("Pendulum-v1", verbose=1, **{**tiny_kwargs, "pretrain_steps": 40})
    model.set_logger(configure(str(tmp_path), ["stdout", "csv"]))
    model.learn(101, progress_bar=True)  # the burst at step 101, nothing after it
    out = capsys.readouterr().out
    lines = [line for line in out.splitlines() if line.startswith("Pretraining burst: ")]
    assert lines[0] == "Pretraining burst: 40 updates on the seed data before collection continues."
    assert [line.split(" updates,")[0] for line in lines[1:]] == [f"Pretraining burst: {n}/40" for n in range(2, 41, 2)]
    assert "updates/s, about" in lines[-2] and lines[-2].endswith("left") and "updates/s, done in" in lines[-1]

    log = pd.read_csv(tmp_path / "progress.csv")
    burst = log.dropna(subset=["train/burst_updates"])  # a row per report, during the burst
    assert burst["train/burst_updates"].tolist() == list(range(2, 41, 2))
    assert burst["train/consistency_loss"].notna().all() and (burst["train/burst_updates_per_s"] > 0).all()


def test_load_or_set_env_with_other_spaces_names_both_and_the_env(tmp_path, tiny_kwargs):
    TDMPCPC2("Pendulum-v1", **tiny_kwargs).save(tmp_path / "m")
    message = (
        r"The env 'MountainCarContinuous-v0' does not fit the model saved at .*m\.zip: the model has observation "
        r"space Box\(\[-1\. -1\. -8\.\], \[1\. 1\. 8\.\], \(3,\), float32\) .* the env has Box\(.*\(2,\), float32\)"
    )
    with pytest.raises(ValueError, match=message):
        TDMPCPC2.load(tmp_path / "m.zip", env=gym.make("MountainCarContinuous-v0"))
    model = TDMPCPC2.load(tmp_path / "m.zip")
    with pytest.raises(
        ValueError, match=r"The env 'MountainCarContinuous-v0' does not fit this model: .*\(3,\).*\(2,\)"
    ):
        model.set_env(make_vec_env("MountainCarContinuous-v0"))


def test_image_observations_are_reported_with_the_envs_own_shape():
    env = gym.make("Pendulum-v1")
    env.observation_space = gym.spaces.Box(0, 255, (64, 64, 3), np.uint8)
    with pytest.raises(TypeError, match=r"\(64, 64, 3\)") as error:
        TDMPCPC2(env)
    assert "(3, 64, 64)" not in str(error.value)  # not SB3's transposed view


def test_a_foreign_envs_package_is_refused_with_both_paths(tmp_path):
    (tmp_path / "envs").mkdir()
    (tmp_path / "envs" / "__init__.py").write_text("MY_OWN_ENVS = True\n")  # a user's own envs package in the cwd
    result = subprocess.run(
        [sys.executable, "-c", "import sb3_tdmpc_pc2"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert result.returncode != 0
    error = result.stderr.strip().splitlines()[-1]
    mine, ours = (tmp_path / "envs").resolve(), ROOT / "envs"
    assert (
        error.startswith(
            f"ImportError: Another module named 'envs' ({mine}) shadows sb3_tdmpc_pc2's environment package ({ours})"
        )
        and "Rename your 'envs' folder" in error
    )


def test_module_qualified_ids_need_no_import():
    """Gymnasium >= 1.0 has no plugin entry points: ``"envs:ID"`` imports our package as it makes the env."""
    code = "import gymnasium as gym; env = gym.make('envs:h1hand-run'); print(env.spec.id, env.observation_space.shape)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert result.stdout.split() == ["h1hand-run", "(151,)"]


@pytest.mark.parametrize("order", [("cartpole-swingup", "h1hand-run"), ("h1hand-run", "cartpole-swingup")])
def test_renderers_are_released_at_exit_without_close(order):
    """dm-control and mujoco share one EGL display: exiting with both rendering must not print EGLErrors."""
    if gl_backend_error() is not None:
        pytest.skip(gl_backend_error())
    code = "import gymnasium as gym, envs\n" + "".join(
        f"e{i} = gym.make({env_id!r}, render_mode='rgb_array'); e{i}.reset(seed=0); print(e{i}.render().shape)\n"
        for i, env_id in enumerate(order)
    )
    result = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        env={**os.environ, "MUJOCO_GL": "egl"},
    )
    assert result.returncode == 0 and len(result.stdout.splitlines()) == 2
    assert "EGLError" not in result.stderr and "Exception ignored" not in result.stderr, result.stderr[-2000:]


def test_readme_paths_resolve_in_a_clone():
    """Every repository path named in README.md and in the docs pages (docs/**/*.md) exists in a clone."""
    from tests.test_docs import DOCS_PAGES, repository_paths

    text = (ROOT / "README.md").read_text()
    assert "../" not in text  # nothing outside the repository
    paths = repository_paths(text)
    assert {
        "zoo_configs/tdmpcpc2.yml",
        "envs/h1hand/figures.json",
        "BENCHMARKS.md",
        "sb3_tdmpc_pc2/presets.py",
    } <= paths
    assert [path for path in sorted(paths) if not (ROOT / path).exists()] == []
    docs = set().union(*(repository_paths(page.read_text()) for page in DOCS_PAGES))
    assert {"zoo_configs/cpu_small", "envs/h1hand/figures.json", "sb3_tdmpc_pc2/losses.py"} <= docs
    assert [path for path in sorted(docs) if not (ROOT / path).exists()] == []


# ---------------------------------------------------------------------------------------------- issue 20
def test_a_batch_that_never_fits_the_buffer_is_refused(tmp_path, tiny_kwargs):
    # The call: 300 steps of buffer for windows of 3 + 512 steps; it used to learn 600 steps with 0 updates.
    message = (
        r"batch_size=512 needs 515 steps \(horizon 3 \+ batch_size / n_envs\), but buffer_size=300 keeps 300, "
        r"so no update would ever run\. Use buffer_size >= 515 or batch_size <= 297\."
    )
    with pytest.raises(ValueError, match=message):
        TDMPCPC2(
            "Pendulum-v1", preset="cpu-demo", buffer_size=300, batch_size=512, learning_starts=200, pretrain_steps=5
        )
    # Fits with one env, not with 8: each env's stream keeps buffer_size // n_envs steps.
    kwargs = {**tiny_kwargs, "buffer_size": 30}  # batch_size 16, horizon 3
    TDMPCPC2("Pendulum-v1", **kwargs).save(tmp_path / "m")
    eight = (
        r"batch_size=16 needs 5 steps per env \(n_envs=8\) .* but buffer_size=30 keeps 4 per env \(n_envs=8\), .* "
        r"Use buffer_size >= 40 or batch_size <= 8 or fewer envs\."
    )
    with pytest.raises(ValueError, match=eight):
        TDMPCPC2.load(tmp_path / "m.zip", env=make_vec_env("Pendulum-v1", n_envs=8))
    predictor = TDMPCPC2.load(tmp_path / "m.zip", buffer_size=1)  # SB3's idiom to load for predict only: no env
    assert predictor.predict(np.zeros(3, np.float32))[0].shape == (1,)
    with pytest.raises(ValueError, match=r"batch_size=16 needs 19 steps .* but buffer_size=1 keeps 4, "):
        predictor.set_env(make_vec_env("Pendulum-v1"))  # to learn: refused
    model = TDMPCPC2.load(tmp_path / "m.zip")
    model.batch_size = 64  # changed after construction (set_env keeps n_envs): refused when the env is set
    with pytest.raises(
        ValueError, match=r"batch_size=64 needs 67 steps .* Use buffer_size >= 67 or batch_size <= 27\."
    ):
        model.set_env(make_vec_env("Pendulum-v1"))


def _headless_child_env() -> dict[str, str]:
    """This process's environment without a display and without ``MUJOCO_GL``, as on a fresh headless machine."""
    unset = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY", "WAYLAND_DISPLAY")
    return {key: value for key, value in os.environ.items() if key not in unset}


def test_h1hand_renders_headless_in_a_fresh_process():
    """Without ``MUJOCO_GL`` h1hand picks EGL (else OSMesa) itself, as DMC does; it used to need a DMC env first."""
    import ctypes.util

    if not (ctypes.util.find_library("EGL") or ctypes.util.find_library("OSMesa")):
        pytest.skip("neither libEGL nor libOSMesa is installed (apt libegl1 or libosmesa6)")
    code = (
        "import os, sys, gymnasium as gym, envs\n"
        "env = gym.make('h1hand-run', render_mode='rgb_array', width=64, height=48)\n"
        "env.reset(seed=0)\n"
        "frame = env.render()\n"
        "print(frame.shape, frame.std() > 0, os.environ['MUJOCO_GL'], 'dm_control' in sys.modules)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT, env=_headless_child_env()
    )
    assert result.returncode == 0, result.stderr[-2000:]
    shape, varied, backend, dm_control = result.stdout.strip().rsplit(" ", 3)
    assert (shape, varied, dm_control) == ("(48, 64, 3)", "True", "False") and backend in ("egl", "osmesa")

    # mujoco imported first chose GLFW (a display): a clear error with the fix, not mujoco's FatalError.
    code = "import mujoco\n" + code
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT, env=_headless_child_env()
    )
    assert result.returncode != 0
    assert (
        result.stderr.strip()
        .splitlines()[-1]
        .startswith("RuntimeError: mujoco was imported before a headless OpenGL backend was chosen")
    ), result.stderr[-2000:]
    assert "Set MUJOCO_GL=egl (or osmesa) before Python starts" in result.stderr


def test_unknown_keywords_name_the_class_and_the_closest_names(tmp_path, tiny_kwargs):
    from sb3_tdmpc_pc2.keywords import UnknownKeywordError

    with pytest.raises(TypeError, match=r"^TDMPCPC2 got an unknown keyword 'horizn'\. Did you mean 'horizon'\?$"):
        TDMPCPC2("Pendulum-v1", horizn=3)
    with pytest.raises(
        UnknownKeywordError,
        match=r"^TDMPC2 got an unknown keyword 'prior_cof'\. Did you mean "
        r"'prior_coef' or 'reward_coef'\?",
    ):
        TDMPC2("Pendulum-v1", preset="cpu-demo", prior_cof=0.5)
    with pytest.raises(
        UnknownKeywordError,
        match=r"'latent_dim': it is a key of policy_kwargs; pass "
        r"policy_kwargs=dict\(latent_dim=\.\.\.\)",
    ):
        TDMPCPC2("Pendulum-v1", latent_dim=32)
    with pytest.raises(UnknownKeywordError, match=r"'zzz'; its keywords are awac_lambda, batch_size, .*, vmin\.$"):
        TDMPCPC2("Pendulum-v1", zzz=1)
    TDMPCPC2("Pendulum-v1", **tiny_kwargs).save(tmp_path / "m")
    with pytest.raises(
        UnknownKeywordError,
        match=r"^TDMPCPC2\.load got an unknown keyword 'lerning_starts'\. "
        r"Did you mean 'learning_starts' or 'learning_rate'\?$",
    ):
        TDMPCPC2.load(tmp_path / "m.zip", lerning_starts=10)
    assert TDMPCPC2.load(tmp_path / "m.zip", learning_starts=10, device="cpu").learning_starts == 10


def test_load_and_set_env_take_an_env_id(tmp_path, tiny_kwargs):
    TDMPCPC2("Pendulum-v1", **tiny_kwargs).save(tmp_path / "m")
    model = TDMPCPC2.load(tmp_path / "m.zip", env="Pendulum-v1")  # SB3 said "not a Gymnasium environment"
    assert model.get_env().num_envs == 1 and model.get_env().get_attr("spec")[0].id == "Pendulum-v1"
    model.learning_starts = 0
    model.learn(5)
    assert model.num_timesteps == 5
    model.set_env("Pendulum-v1")
    assert model.get_env().get_attr("spec")[0].id == "Pendulum-v1"
    with pytest.raises(ValueError, match=r"The env 'MountainCarContinuous-v0' does not fit the model saved at"):
        TDMPCPC2.load(tmp_path / "m.zip", env="MountainCarContinuous-v0")
