"""Issue 31, the newcomer's fourth round: what a new user hit, each pinned by a test."""

import os
import re
import stat

import pytest

from sb3_tdmpc_pc2 import TDMPCPC2
from sb3_tdmpc_pc2.atomic import write_atomically


@pytest.fixture
def umask():
    """``umask(mask)`` sets the process umask for the test; the old one is restored after it."""
    old = os.umask(0o022)
    os.umask(old)
    yield os.umask
    os.umask(old)


def _mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.mark.parametrize("mask", [0o022, 0o027, 0o077], ids=oct)
def test_written_files_get_the_mode_of_a_plain_open(tmp_path, tiny_kwargs, umask, mask):
    umask(mask)
    expected = 0o666 & ~mask
    plain = tmp_path / "plain"
    plain.write_bytes(b"")
    assert _mode(plain) == expected
    write_atomically(tmp_path / "atomic.bin", lambda file: file.write(b"data"))
    assert _mode(tmp_path / "atomic.bin") == expected
    model = TDMPCPC2("Pendulum-v1", **tiny_kwargs)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    assert _mode(tmp_path / "model.zip") == expected and _mode(tmp_path / "buffer.pkl") == expected
    assert sorted(p.name for p in tmp_path.iterdir()) == ["atomic.bin", "buffer.pkl", "model.zip", "plain"]


def test_save_replay_buffer_writes_only_the_filled_rows_and_loads_back_to_full_capacity(tmp_path, tiny_kwargs):
    model = TDMPCPC2("Pendulum-v1", seed=0, **{**tiny_kwargs, "buffer_size": 200_000})
    model.learn(150)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    full = model.replay_buffer.nbytes  # 200k rows of 3 + 3 x 1 + 1 floats and 2 flags: 6 MB
    assert (tmp_path / "buffer.pkl").stat().st_size < full / 100  # 150 rows
    with open(tmp_path / "stream.pkl", "wb") as file:  # a file object too
        model.save_replay_buffer(file)
    assert (tmp_path / "stream.pkl").stat().st_size < full / 100

    loaded = TDMPCPC2.load(tmp_path / "model", env="Pendulum-v1")
    loaded.load_replay_buffer(tmp_path / "buffer")
    buffer = loaded.replay_buffer
    assert buffer.observations.shape == model.replay_buffer.observations.shape and buffer.size() == 150
    for name in ("observations", "actions", "plan_mean", "plan_std", "rewards", "dones", "timeouts"):
        assert (getattr(buffer, name) == getattr(model.replay_buffer, name)).all(), name
    assert not hasattr(buffer, "_cut_arrays")
    loaded.learn(50, reset_num_timesteps=False)  # the round trip goes on learning, into the restored capacity
    assert buffer.size() == 200 and loaded.num_timesteps == 200


def test_a_replay_buffer_of_another_n_envs_is_refused_at_load(tmp_path, tiny_kwargs):
    from stable_baselines3.common.env_util import make_vec_env

    model = TDMPCPC2("Pendulum-v1", seed=0, **tiny_kwargs)
    model.learn(110)
    model.save_replay_buffer(tmp_path / "buffer")
    two = TDMPCPC2(make_vec_env("Pendulum-v1", n_envs=2), seed=0, **tiny_kwargs)
    own = two.replay_buffer
    message = r"saved with n_envs=1, .* n_envs=2.* an env of 1 envs"
    with pytest.raises(ValueError, match=message):
        two.load_replay_buffer(tmp_path / "buffer.pkl")
    assert two.replay_buffer is own  # left as it was
    two.learn(110)  # and it learns as before


def test_a_misspelt_policy_kwargs_key_gets_did_you_mean():
    from sb3_tdmpc_pc2 import TDMPC2
    from sb3_tdmpc_pc2.keywords import UnknownKeywordError

    message = (
        r"^TDMPCPC2 got an unknown key 'latent_dims' in policy_kwargs\. Did you mean 'latent_dim'( or 'enc_dim')?\?$"
    )
    with pytest.raises(UnknownKeywordError, match=message):
        TDMPCPC2("Pendulum-v1", policy_kwargs=dict(latent_dims=32))
    with pytest.raises(UnknownKeywordError, match=r"TDMPC2 got an unknown key 'compiled' in policy_kwargs\. Did you"):
        TDMPC2("Pendulum-v1", preset="cpu-demo", policy_kwargs=dict(compiled=False))
    # a keyword of the algorithm itself, which it passes to the policy: pointed to the top level
    with pytest.raises(UnknownKeywordError, match=r"'num_bins' in policy_kwargs: it is a keyword of TDMPCPC2; pass "):
        TDMPCPC2("Pendulum-v1", policy_kwargs=dict(num_bins=51))
    with pytest.raises(UnknownKeywordError, match=r"'horizon' in policy_kwargs: it is a keyword of TDMPCPC2"):
        TDMPCPC2("Pendulum-v1", policy_kwargs=dict(horizon=5))
    model = TDMPCPC2("Pendulum-v1", model_size=1, policy_kwargs=dict(model_size=1, num_q=3, dropout=0.0, compile=False))
    assert model.policy.size.num_q == 3


@pytest.mark.parametrize(
    "keyword, value, expected",
    [
        ("num_samples", "64", "an int"),
        ("batch_size", 64.0, "an int"),
        ("horizon", True, "an int"),
        ("iterations", "3", "an int or None"),
        ("learning_starts", "100", "an int or None"),
        ("prior_coef", "1.0", "a float"),
        ("tau", False, "a float"),
        ("discount", "0.99", "a float or None"),
        ("learning_rate", "3e-4", "a float or a schedule"),
        ("episodic", "False", "a bool"),
    ],
)
def test_a_hyperparameter_of_the_wrong_type_is_a_clear_type_error(keyword, value, expected):
    kind = type(value).__name__
    message = re.escape(f"Invalid hyperparameter: {keyword} must be {expected}, got {value!r} (a {kind}).")
    with pytest.raises(TypeError, match=f"^{message}$"):
        TDMPCPC2("Pendulum-v1", **{keyword: value})


def test_numpy_numbers_and_ints_for_floats_are_accepted_and_negative_seed_steps_refused():
    import numpy as np

    model = TDMPCPC2("Pendulum-v1", model_size=1, num_samples=np.int64(64), tau=1, prior_coef=np.float32(0.5))
    assert model.num_samples == 64
    with pytest.raises(ValueError, match=r"^Invalid hyperparameter: learning_starts must be >= 0, got -10\.$"):
        TDMPCPC2("Pendulum-v1", learning_starts=-10)


def test_tdmpc2_and_the_tdmpc2_objective_share_every_default():
    from sb3_tdmpc_pc2 import TDMPC2
    from sb3_tdmpc_pc2.keywords import keyword_names

    baseline = TDMPC2("Pendulum-v1", model_size=1)
    same = TDMPCPC2("Pendulum-v1", model_size=1, policy_objective="tdmpc2")
    names = set(keyword_names(TDMPCPC2.__init__)) - {"policy", "env", "preset", "_init_setup_model", "device"}
    names = {name for name in names if hasattr(baseline, name)}
    assert {"prior_coef", "policy_objective", "horizon", "num_samples", "learning_starts"} <= names
    assert {name: getattr(baseline, name) for name in names} == {name: getattr(same, name) for name in names}
    assert baseline.prior_coef == same.prior_coef == 0.0  # the objective has no prior term
    assert TDMPCPC2("Pendulum-v1", model_size=1).prior_coef == 1.0  # the paper's beta
    assert TDMPCPC2("Pendulum-v1", model_size=1, policy_objective="tdmpc_bc").prior_coef == 1.0
    assert TDMPC2("Pendulum-v1", model_size=1, prior_coef=2.0).prior_coef == 2.0  # given: kept


ZOO_TINY = [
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


def test_a_variant_config_trains_through_the_zoo_as_zoo_md_shows(tmp_path):
    pytest.importorskip("rl_zoo3")
    import yaml

    from sb3_tdmpc_pc2.zoo import CONFIG_DIR, main

    env, logs = "cartpole-balance", tmp_path / "logs"
    variant = CONFIG_DIR / "cpu_small" / "bc.yml"
    assert yaml.safe_load(variant.read_text())["base"] == "tdmpcpc2.yml"  # a derived variant, no entries of its own
    common = ["--env", env, "-n", "110", "-f", str(logs), "--eval-freq", "-1", "--seed", "0", "--verbose", "0"]
    main(["train", "--algo", "tdmpcpc2", "--conf-file", str(variant), *common, "--hyperparams", *ZOO_TINY])
    run = logs / "tdmpcpc2" / f"{env}_1"
    model = TDMPCPC2.load(run / f"{env}.zip")
    assert model.policy_objective == "bc" and model.num_samples == 16  # the variant's key, and the override
    config = dict(yaml.load((run / env / "config.yml").read_text(), Loader=yaml.UnsafeLoader))
    assert config["policy_objective"] == "bc" and config["scale_threshold"] == 2.0  # the base's entry, resolved
    with pytest.raises(SystemExit, match=r"bc\.yml is a variant of algo tdmpcpc2: pass --algo tdmpcpc2"):
        main(["train", "--algo", "tdmpc2", f"--conf-file={variant}", *common])


class _Threads:
    """Records torch's thread count at every step of ``learn`` (a callback) and in every ``predict``."""

    def __init__(self, model):
        import torch as th
        from stable_baselines3.common.callbacks import BaseCallback

        self.learn, self.predict = [], []
        seen = self.learn

        class Record(BaseCallback):
            def _on_step(self) -> bool:
                seen.append(th.get_num_threads())
                return True

        self.callback = Record()
        predict = model.policy.predict

        def recording_predict(*args, **kwargs):
            self.predict.append(th.get_num_threads())
            return predict(*args, **kwargs)

        model.policy.predict = recording_predict


@pytest.fixture
def torch_default_threads(monkeypatch):
    """``torch_default_threads(n)``: as if torch had started with ``n`` threads (one per core) and nobody had set them
    since; the tests' own count (1, set by conftest) is restored after."""
    import torch as th

    import sb3_tdmpc_pc2.presets as presets

    before = th.get_num_threads()
    # Nobody chose a count yet: not an earlier test of this process (choose_threads), not the environment.
    monkeypatch.setattr(presets, "_chosen", False)
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        monkeypatch.delenv(name, raising=False)

    def make(n):
        monkeypatch.setattr(presets, "_IMPORT_THREADS", n)
        th.set_num_threads(n)

    yield make
    th.set_num_threads(before)


def _learn_and_predict(model, steps=5):
    import numpy as np

    threads = _Threads(model)
    with pytest.warns(UserWarning, match="within the seed phase"):
        model.learn(steps, callback=threads.callback)
    model.predict(np.zeros(3, dtype=np.float32))
    return threads


def test_small_models_learn_and_predict_on_one_thread_and_restore_torchs_count(torch_default_threads, tiny_kwargs):
    import torch as th

    torch_default_threads(2)
    for model in (
        TDMPCPC2("Pendulum-v1", **tiny_kwargs),  # explicit small sizes
        TDMPCPC2("Pendulum-v1", preset="cpu-demo", learning_starts=100),
        TDMPCPC2("Pendulum-v1", model_size=1, learning_starts=100),
        TDMPCPC2("Pendulum-v1", learning_starts=100, policy_kwargs=dict(latent_dim=64, mlp_dim=128, enc_dim=128)),
    ):
        threads = _learn_and_predict(model)
        assert set(threads.learn) == {1} and threads.predict == [1]
        assert th.get_num_threads() == 2  # restored after each
    threads = _learn_and_predict(TDMPCPC2("Pendulum-v1", learning_starts=100))  # the 5M default: torch's own count
    assert set(threads.learn) == {2} and threads.predict == [2]


def test_a_thread_count_the_user_chose_is_kept(torch_default_threads, tiny_kwargs, monkeypatch):
    import torch as th

    import sb3_tdmpc_pc2.presets as presets

    torch_default_threads(1)
    th.set_num_threads(2)  # torch.set_num_threads by the user, after the import
    threads = _learn_and_predict(TDMPCPC2("Pendulum-v1", **tiny_kwargs))
    assert set(threads.learn) == {2} and threads.predict == [2]

    torch_default_threads(2)
    threads = _learn_and_predict(TDMPCPC2("Pendulum-v1", num_threads=2, **tiny_kwargs))  # the explicit option
    assert set(threads.learn) == {2} and threads.predict == [2]
    threads = _learn_and_predict(TDMPCPC2("Pendulum-v1", num_threads=None, **tiny_kwargs))  # torch's, as it is
    assert set(threads.learn) == {2} and threads.predict == [2]
    monkeypatch.setattr(presets, "_chosen", False)
    presets.choose_threads(2)  # the command lines' --threads / --num-threads, equal to torch's default here
    assert presets._chosen and th.get_num_threads() == 2
    threads = _learn_and_predict(TDMPCPC2("Pendulum-v1", **tiny_kwargs))
    assert set(threads.learn) == {2} and threads.predict == [2]
    monkeypatch.setattr(presets, "_chosen", False)
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    threads = _learn_and_predict(TDMPCPC2("Pendulum-v1", **tiny_kwargs))
    assert set(threads.learn) == {2} and threads.predict == [2]

    with pytest.raises(ValueError, match=r"num_threads must be 'auto', None or >= 1, got 0"):
        TDMPCPC2("Pendulum-v1", num_threads=0)


def test_record_video_help_lists_num_threads(capsys):
    pytest.importorskip("rl_zoo3")
    from sb3_tdmpc_pc2.zoo import main

    with pytest.raises(SystemExit) as exit_:
        main(["record_video", "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert "--num-threads NUM_THREADS" in out and "--n-timesteps" in out  # ours beside rl-zoo3's own flags


def test_every_zoo_subcommand_takes_num_threads_as_the_users_choice(tmp_path, torch_default_threads, monkeypatch):
    pytest.importorskip("rl_zoo3")
    import torch as th

    import sb3_tdmpc_pc2.presets as presets
    from sb3_tdmpc_pc2.zoo import main

    torch_default_threads(2)
    seen = []
    monkeypatch.setattr(presets, "_chosen", False)
    monkeypatch.setattr(TDMPCPC2, "learn", lambda self, *a, **k: seen.append(presets.threads_chosen()) or self)
    env, logs = "cartpole-balance", tmp_path / "logs"
    common = ["--algo", "tdmpcpc2", "--env", env, "-f", str(logs), "--seed", "0"]
    main(["train", *common, "-n", "10", "--eval-freq", "-1", "--verbose", "0", "--hyperparams", *ZOO_TINY])
    assert seen == [False] and th.get_num_threads() == 2  # no --num-threads: the model's rule decides
    main(["train", *common, "-n", "10", "--eval-freq", "-1", "--num-threads", "2", "--hyperparams", *ZOO_TINY])
    assert seen == [False, True]  # --num-threads 2, though torch's default is 2 too


def test_a_compiled_cpu_small_model_imports_inductor_without_script_method_warnings():
    """Inductor's first compile imports torch.utils.mkldnn (through torch.fx.experimental.optimization), whose class
    bodies call the deprecated torch.jit.script_method: 14 DeprecationWarnings in every zoo run of a cpu_small
    config (compile=True). A fresh process, as a zoo run is."""
    script = """
import warnings
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    from sb3_tdmpc_pc2.zoo import register
    register()
    from sb3_tdmpc_pc2 import TDMPCPC2
    TDMPCPC2("Pendulum-v1", preset="cpu-demo", policy_kwargs=dict(compile=True))  # as cpu_small's entries
    import torch._inductor.fx_passes.pre_grad  # what torch.compile's Inductor imports as it compiles
    import torch.utils.mkldnn
print(sum("script_method" in str(w.message) for w in caught), "script_method warnings")
import importlib
with warnings.catch_warnings(record=True) as again:
    warnings.simplefilter("always")
    importlib.reload(torch.utils.mkldnn)  # the filter was scoped to our import: torch's own warning still works
print(sum("script_method" in str(w.message) for w in again), "after a reload")
"""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout
    assert out.splitlines()[-2:] == ["0 script_method warnings", "14 after a reload"]
