"""Issue 39, the newcomer's fifth round: what a new user hit, each pinned by a test."""

import ast
from pathlib import Path

import sb3_tdmpc_pc2

PACKAGE = Path(sb3_tdmpc_pc2.__file__).resolve().parent


# -------------------------------------------------------------------- 7: imports run one way
def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _import_graph() -> dict[str, set[str]]:
    """Every import between the package's modules, function-level and ``if TYPE_CHECKING:`` ones included.

    ``from PKG import NAME`` counts as an import of ``PKG.NAME`` where that is a module, else of ``PKG``;
    the implicit import of a module's parent packages is left out (it would make every module a cycle with
    ``sb3_tdmpc_pc2/__init__.py``)."""
    modules = {_module_name(path): path for path in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*anchor, *([base] if base else [])])
                targets = [
                    f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base for alias in node.names
                ]
            graph[name].update(t for t in targets if t in modules and t != name)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import cycles of ``graph`` (one path per strongly connected component of more than one module)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for nxt in sorted(graph[node]):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                top = stack.pop()
                component.append(top)
                if top == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_no_import_cycles_among_the_package_modules():
    graph = _import_graph()
    assert _cycles(graph) == []


def test_the_algorithm_imports_neither_subpackage():
    graph = _import_graph()
    top = [name for name in graph if name.count(".") == 1 and not name.endswith(("experiments", "benchmarks"))]
    aliases = {
        "sb3_tdmpc_pc2.aggregate",
        "sb3_tdmpc_pc2.benchmark",
        "sb3_tdmpc_pc2.compare",
        "sb3_tdmpc_pc2.profile_small",
    }
    leaks = {
        name: sorted(t for t in graph[name] if t.startswith(("sb3_tdmpc_pc2.experiments", "sb3_tdmpc_pc2.benchmarks")))
        for name in top
        if name not in aliases
    }
    assert {name: found for name, found in leaks.items() if found} == {}


def test_zoo_patches_nothing_through_unittest_mock():
    tree = ast.parse((PACKAGE / "zoo.py").read_text())
    imported = {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}
    imported |= {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    assert not any(name and name.startswith("unittest") for name in imported)


# -------------------------------------------------------------------- 1: relative config paths, outside the clone
def _installed_prefix(tmp_path, monkeypatch):
    """A prefix whose ``share/sb3_tdmpc_pc2/zoo_configs`` is a copy of ours (a non-editable install's), with the
    checkout's folder out of reach, and the working directory an empty folder outside the clone."""
    import shutil
    import sys

    from sb3_tdmpc_pc2 import config_files
    from sb3_tdmpc_pc2.zoo import CONFIG_DIR

    prefix = tmp_path / "prefix"
    shutil.copytree(CONFIG_DIR, prefix / config_files.INSTALLED_CONFIGS)
    monkeypatch.setattr(sys, "prefix", str(prefix))
    monkeypatch.setenv("SB3_TDMPC_ZOO_CONFIGS", str(prefix / config_files.INSTALLED_CONFIGS))
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    return prefix


def test_train_finds_a_documented_relative_conf_file_in_the_installed_copy(tmp_path, monkeypatch):
    import sys

    import rl_zoo3.train

    from sb3_tdmpc_pc2.zoo import main

    prefix = _installed_prefix(tmp_path, monkeypatch)
    seen = {}
    monkeypatch.setattr(rl_zoo3.train, "train", lambda: seen.setdefault("argv", list(sys.argv)))
    conf = "zoo_configs/cpu_small/tdmpcpc2.yml"
    main(["train", "--algo", "tdmpcpc2", "--env", "cartpole-swingup", "--conf-file", conf])
    given = Path(seen["argv"][seen["argv"].index("--conf-file") + 1])
    assert given.is_file() and given.resolve() == (prefix / "share" / "sb3_tdmpc_pc2" / conf).resolve()


def test_a_conf_file_found_nowhere_names_both_places_looked(tmp_path, monkeypatch):
    import pytest

    from sb3_tdmpc_pc2.zoo import main

    prefix = _installed_prefix(tmp_path, monkeypatch)
    with pytest.raises(SystemExit) as error:
        main(["train", "--algo", "tdmpcpc2", "--env", "cartpole-swingup", "--conf-file", "zoo_configs/nope.yml"])
    message = str(error.value)
    assert str(tmp_path / "work" / "zoo_configs" / "nope.yml") in message
    assert str(prefix / "share" / "sb3_tdmpc_pc2" / "zoo_configs" / "nope.yml") in message


def test_compare_finds_a_documented_relative_conf_dir_in_the_installed_copy(tmp_path, monkeypatch):
    import pytest

    from sb3_tdmpc_pc2.experiments import compare

    _installed_prefix(tmp_path, monkeypatch)
    seen = {}

    def stop(names, conf_dir):
        seen["conf_dir"] = conf_dir
        raise SystemExit(0)

    monkeypatch.setattr(compare, "resolve_algos", stop)
    with pytest.raises(SystemExit):
        compare.main(
            ["--env", "Pendulum-v1", "--timesteps", "100", "--algos", "tdmpcpc2", "--conf-dir", "zoo_configs/cpu_small"]
        )
    assert (seen["conf_dir"] / "tdmpcpc2.yml").is_file()
    with pytest.raises(ValueError, match="Looked in .*work/zoo_configs/small and in .*prefix/share"):
        compare.main(
            ["--env", "Pendulum-v1", "--timesteps", "100", "--algos", "tdmpcpc2", "--conf-dir", "zoo_configs/small"]
        )


def test_record_video_help_lists_num_threads(capsys):
    import pytest

    from sb3_tdmpc_pc2.zoo import main

    with pytest.raises(SystemExit):
        main(["record_video", "--help"])
    out = capsys.readouterr().out
    assert "--num-threads" in out and "--algo" in out


# -------------------------------------------------------------------- 5: HumanoidBench's IDs
def test_humanoidbench_v0_ids_of_all_14_tasks_are_our_envs():
    import gymnasium as gym

    from envs import h1hand

    assert len(h1hand.TASK_NAMES) == 14
    for task in h1hand.TASK_NAMES:
        ours, theirs = gym.spec(f"h1hand-{task}"), gym.spec(f"h1hand-{task}-v0")
        assert (theirs.entry_point, theirs.kwargs, theirs.max_episode_steps) == (
            ours.entry_point,
            ours.kwargs,
            ours.max_episode_steps,
        )
    env = gym.make("h1hand-run-v0")
    assert env.action_space.shape == (61,) and env.unwrapped.metadata["implementation"] == "sb3_tdmpc_pc2"
    env.close()


def test_the_short_h1hand_names_stay_themselves_beside_the_v0_ids(recwarn):
    import gymnasium as gym

    env = gym.make("h1hand-run")  # not resolved to the highest version, -v0, with Gymnasium's warning
    assert env.spec.id == "h1hand-run"
    assert not [w for w in recwarn if "versioned" in str(w.message)]
    env.close()


# -------------------------------------------------------------------- 3: bad inputs, each with a clear error
def test_gamma_points_to_discount(tiny_kwargs):
    import pytest

    from sb3_tdmpc_pc2 import TDMPCPC2

    with pytest.raises(TypeError, match=r"'gamma'.*'discount'; pass discount=\.\.\. instead\.$"):
        TDMPCPC2("Pendulum-v1", gamma=0.9, **tiny_kwargs)


def test_an_unbounded_action_space_names_the_fix(tiny_kwargs):
    import gymnasium as gym
    import numpy as np
    import pytest
    from gymnasium import spaces

    from sb3_tdmpc_pc2 import TDMPCPC2

    class Unbounded(gym.Env):
        observation_space = spaces.Box(-1, 1, (3,))
        action_space = spaces.Box(-np.inf, np.inf, (2,))

        def reset(self, seed=None, options=None):
            return np.zeros(3, np.float32), {}

        def step(self, action):
            return np.zeros(3, np.float32), 0.0, False, False, {}

    with pytest.raises(ValueError, match="finite bounds.*RescaleAction"):
        TDMPCPC2(Unbounded(), **tiny_kwargs)


def test_learn_refuses_negative_timesteps(tiny_kwargs):
    import pytest

    from sb3_tdmpc_pc2 import TDMPCPC2

    model = TDMPCPC2("Pendulum-v1", **tiny_kwargs)
    with pytest.raises(ValueError, match=r"total_timesteps=-5.*must be >= 0"):
        model.learn(total_timesteps=-5)


def test_predict_refuses_a_nan_observation(tiny_kwargs):
    import numpy as np
    import pytest

    from sb3_tdmpc_pc2 import TDMPCPC2

    model = TDMPCPC2("Pendulum-v1", **tiny_kwargs)
    with pytest.raises(ValueError, match=r"NaN or inf \(at index \[0\]\)"):
        model.predict(np.array([np.nan, 0.0, 0.0], dtype=np.float32))
    with pytest.raises(ValueError, match=r"NaN or inf \(at index \[1, 2\]\)"):
        model.predict(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, np.inf]], dtype=np.float32))
    model.predict(np.zeros(3, dtype=np.float32))  # a finite one is planned


def test_load_names_a_sac_model_and_a_zip_without_data(tmp_path):
    import io
    import zipfile

    import pytest
    from stable_baselines3 import SAC

    from sb3_tdmpc_pc2 import TDMPCPC2

    SAC("MlpPolicy", "Pendulum-v1", buffer_size=100).save(tmp_path / "sac.zip")
    with pytest.raises(ValueError, match=r"is a SAC model \(its policy is .*SACPolicy\).*SAC\.load"):
        TDMPCPC2.load(tmp_path / "sac.zip")
    with pytest.raises(ValueError, match="is a SAC model"):
        TDMPCPC2.load(tmp_path / "sac")  # SB3's own ".zip" appended
    with pytest.raises(ValueError, match="is a SAC model"):
        TDMPCPC2.load(io.BytesIO((tmp_path / "sac.zip").read_bytes()))
    with zipfile.ZipFile(tmp_path / "empty.zip", "w") as archive:
        archive.writestr("notes.txt", "")
    with pytest.raises(ValueError, match=r"holds no 'data' entry \(it holds notes.txt\).*TDMPCPC2.save"):
        TDMPCPC2.load(tmp_path / "empty.zip")


# -------------------------------------------------------------------- 2: compiles say so, and leave the ETA alone
def test_a_compile_says_when_it_starts_and_what_it_took(monkeypatch, capsys):
    import torch as th

    from sb3_tdmpc_pc2 import compile as compiling

    real = th.compile
    # Dynamo's own tracing, without Inductor's minutes of C++ (the announcement does not depend on the backend)
    monkeypatch.setattr(th, "compile", lambda fn, **kwargs: real(fn, backend="eager", dynamic=False))

    def planned_action(x):
        return x * 2 + 1

    fn = compiling.maybe_compile(planned_action, True)
    before = compiling.compile_seconds()
    with compiling.announce_compiles(True):
        fn(th.ones(3))
        first = capsys.readouterr().out
        fn(th.ones(3))  # compiled: silent
        assert capsys.readouterr().out == ""
        fn(th.ones(2, 4))  # new shapes: compiled again, said after the fact
        again = capsys.readouterr().out
    assert first.startswith("Compiling the planner (torch.compile)") and "Compiled the planner in " in first
    assert again.startswith("Compiled the planner again (new shapes or a new model) in ")
    assert compiling.compile_seconds() > before
    silent = compiling.maybe_compile(lambda x: x - 1, True)
    silent(th.ones(3))  # outside announce_compiles (verbose 0): no line
    assert capsys.readouterr().out == ""


def test_the_burst_eta_leaves_out_the_compiling_update(monkeypatch, capsys):
    from stable_baselines3.common.logger import configure

    from sb3_tdmpc_pc2 import progress

    clock, compiled = [0.0], [0.0]
    monkeypatch.setattr(progress.time, "perf_counter", lambda: clock[0])
    monkeypatch.setattr(progress, "compile_seconds", lambda: compiled[0])
    burst = progress.BurstProgress(20, configure(None, [""]), step=100, verbose=1, report_every=1)
    burst.min_interval = 0.0
    sums = {"q_loss": progress.th.tensor(1.0)}
    clock[0], compiled[0] = 60.0, 59.9  # the first update compiles for 59.9 s and runs for 0.1 s
    burst.update(1, sums, 1)
    for done in range(2, 21):
        clock[0] += 0.1
        burst.update(done, sums, done)
    lines = capsys.readouterr().out.splitlines()
    assert "2/20 updates, 10.0 updates/s, about 0m02s left" in lines[2]  # not 9 minutes: 59.9 s of compiling
    assert lines[-1].endswith("done in 1m02s (1m00s of it compiling, left out of the rate)")


# -------------------------------------------------------------------- 4: aggregate says where it looked
REPO = PACKAGE.parent


def _aggregate(*args):
    from sb3_tdmpc_pc2.experiments.aggregate import main

    common = ["--algos", "tdmpcpc2", "tdmpc2", "--step", "100000", "--bootstrap-reps", "50", "--no-action-dims"]
    return main([*args, *common])


def test_aggregate_names_runs_dir_task_when_the_runs_lie_elsewhere(tmp_path, monkeypatch):
    import shutil

    import pytest

    monkeypatch.chdir(tmp_path)
    (tmp_path / "my_out").mkdir()  # compare --env cartpole-swingup --out my_out
    shutil.copy(REPO / "results" / "cartpole-swingup" / "evaluations.csv", tmp_path / "my_out")
    with pytest.raises(ValueError) as error:
        _aggregate("--tasks", "cartpole-swingup", "--runs-dir", ".", "--out", "agg")
    message = str(error.value)
    assert "cartpole-swingup: no folder cartpole-swingup" in message
    assert "RUNS_DIR/TASK (--runs-dir .)" in message and "compare with --out RUNS_DIR/TASK" in message


def test_aggregate_without_reference_has_no_published_column_and_counts_one_task(tmp_path, monkeypatch):
    import shutil

    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs" / "cartpole-swingup").mkdir(parents=True)
    shutil.copy(REPO / "results" / "cartpole-swingup" / "evaluations.csv", tmp_path / "runs" / "cartpole-swingup")
    # the published table holds the runs of both evaluation protocols (round 11): one is chosen
    text = _aggregate("--tasks", "cartpole-swingup", "--runs-dir", "runs", "--out", "agg", "--protocol", "fixed")
    assert text.startswith("# Aggregate over 1 task at 100000 steps")
    assert "published" not in text
    assert "| algo | IQM | mean |\n|---|---|---|\n" in text
    assert "| task | action dim | tdmpcpc2 IQM | tdmpcpc2 value bias % | tdmpc2 IQM | tdmpc2 value bias % |" in text


# -------------------------------------------------------------------- 8: the GPU path, on a fake cuda device
def _getitem(x, index):
    import numpy as np
    import torch as th

    aten = th.ops.aten
    """``x[index]`` through aten ops (the Python binding of ``[]`` takes a CUDA device guard, which a CPU build
    lacks): basic indices as views, tensor indices as ``aten.index``."""
    index = index if isinstance(index, tuple) else (index,)
    if any(i is Ellipsis for i in index):
        at = next(k for k, i in enumerate(index) if i is Ellipsis)
        used = sum(1 for i in index if i is not None and i is not Ellipsis)
        index = (*index[:at], *(slice(None),) * (x.dim() - used), *index[at + 1 :])
    dim, advanced = 0, {}
    for i in index:
        if i is None:
            x = aten.unsqueeze.default(x, dim)
            dim += 1
        elif isinstance(i, (int, np.integer)):
            x = aten.select.int(x, dim, int(i))
        elif isinstance(i, slice):
            x = aten.slice.Tensor(x, dim, i.start, i.stop, i.step or 1)
            dim += 1
        else:
            advanced[dim] = i if isinstance(i, th.Tensor) else th.as_tensor(i)
            dim += 1
    if advanced:
        x = aten.index.Tensor(x, [advanced.get(d) for d in range(max(advanced) + 1)])
    return x


def _fake_cuda_transfers():
    """A TorchFunctionMode, built on call (torch is imported lazily in this module)."""
    import torch as th
    from torch.overrides import TorchFunctionMode

    aten = th.ops.aten

    class FakeCudaTransfers(TorchFunctionMode):
        """Device transfers, ``[]`` and ``[] =`` through the dispatcher, where FakeTensorMode fakes them (the Python
        bindings of these take a CUDA device guard, which a CPU build of torch does not have)."""

        def __torch_function__(self, func, types, args=(), kwargs=None):
            kwargs = kwargs or {}
            if func is th.Tensor.to:
                device, dtype, _, _ = th._C._nn._parse_to(*args[1:], **kwargs)
                src = args[0]
                if (device is None or device == src.device) and (dtype is None or dtype == src.dtype):
                    return src
                return aten._to_copy.default(src, dtype=dtype or src.dtype, device=device or src.device)
            if func in (th.as_tensor, th.tensor) and kwargs.get("device") is not None:
                device = th.device(kwargs.pop("device"))
                host = func(*args, **kwargs)
                return aten._to_copy.default(host, device=device) if device.type == "cuda" else host
            if func is th.Tensor.__getitem__:
                return _getitem(*args)
            if func is th.Tensor.__setitem__:
                target, index, value = args
                view = _getitem(target, index)
                if isinstance(value, th.Tensor):
                    aten.copy_.default(view, value)
                else:
                    aten.fill_.Scalar(view, value)
                return None
            return func(*args, **kwargs)

    return FakeCudaTransfers()


def to_fake_cuda(policy, mode):
    import copy

    import torch as th
    from torch._subclasses.fake_tensor import FakeCopyMode

    """A copy of ``policy`` whose parameters and buffers are fake ``cuda`` tensors (its optimisers follow); plain
    tensor attributes stay on the CPU, as ``Module.to`` would leave them on a real GPU."""
    with FakeCopyMode(mode):
        fake = copy.deepcopy(policy)
    moved = {}
    with mode:
        for module in fake.modules():
            for name, p in list(module._parameters.items()):
                if p is not None:
                    new = th.empty(p.shape, dtype=p.dtype, device="cuda")
                    module._parameters[name] = moved[id(p)] = th.nn.Parameter(new, requires_grad=p.requires_grad)
            for name, b in list(module._buffers.items()):
                if b is not None:
                    module._buffers[name] = th.empty(b.shape, dtype=b.dtype, device="cuda")
    for optimizer in (fake.model_optimizer, fake.pi_optimizer):
        assert not optimizer.state, "a fresh model's optimisers have no state yet"
        for group in optimizer.param_groups:
            group["params"] = [moved[id(p)] for p in group["params"]]
    return fake


def fake_cuda_trace():
    """Trace the plan, buffer sampling and both updates (fused and eager) of a tiny model on a fake ``cuda``
    device; run in a child process by the test (it patches torch's autograd entry points for good)."""
    import contextlib

    import numpy as np
    import torch as th
    from torch._subclasses.fake_tensor import FakeTensorMode

    from sb3_tdmpc_pc2 import TDMPCPC2

    model = TDMPCPC2(
        "Pendulum-v1",
        seed=0,
        learning_starts=100,
        batch_size=16,
        buffer_size=200,
        num_samples=16,
        num_elites=4,
        num_pi_trajs=2,
        iterations=2,
        policy_kwargs=dict(latent_dim=16, mlp_dim=32, enc_dim=32, num_q=2, compile=False),
    )
    buffer, rng = model.replay_buffer, np.random.default_rng(0)
    for t in range(60):  # numpy transitions, as collection stores them
        obs = rng.normal(size=(1, 3)).astype(np.float32)
        action = rng.uniform(-1, 1, (1, 1)).astype(np.float32)
        done = np.array([t % 30 == 29])
        buffer.add(
            obs, obs, action, np.ones(1, np.float32), done, [{}], plan_mean=action, plan_std=np.ones_like(action)
        )

    mode = FakeTensorMode()
    fake = to_fake_cuda(model.policy, mode)
    cuda = th.device("cuda", 0)
    # Autograd cannot run on a fake CUDA device of a CPU build (its graph records CUDA streams): the gradients are
    # fake zeros of the parameters' shapes and devices, the rest of the update runs as it is.
    th.set_grad_enabled(False)
    th.enable_grad = contextlib.nullcontext
    th.autograd.grad = lambda outputs, inputs, **kwargs: [th.zeros_like(p) for p in inputs]
    with mode, _fake_cuda_transfers():
        model.policy, model.device, buffer.device = fake, cuda, cuda
        obs = th.zeros(1, 3, device="cuda")
        decision = fake.act(obs, None, None, deterministic=False)
        decision = fake.act(obs, decision.warm_start, np.array([False]), deterministic=False)
        assert {t.device for t in decision} == {cuda}, [t.device for t in decision]
        print("plan: cuda")
        data = buffer.sample(16)
        devices = {name: t.device for name, t in data._asdict().items() if isinstance(t, th.Tensor)}
        assert set(devices.values()) == {cuda}, devices
        print("sample: cuda")
        stats = model._fused_update(data, *model._current_adam_groups())
        assert {t.device for t in stats.values()} == {cuda}, {k: t.device for k, t in stats.items()}
        for optimizer in (fake.model_optimizer, fake.pi_optimizer):
            for state in optimizer.state.values():
                assert {t.device for t in state.values()} == {cuda}, {k: t.device for k, t in state.items()}
        print("update: cuda")
        params = [p for o in (fake.model_optimizer, fake.pi_optimizer) for g in o.param_groups for p in g["params"]]
        th.Tensor.backward = lambda self, *a, **k: [setattr(p, "grad", th.zeros_like(p)) for p in params] and None
        model._fused_step = None
        stats = model._update(16)
        assert {t.device for t in stats.values()} == {cuda}, {k: t.device for k, t in stats.items()}
        print("eager update: cuda")
        try:
            fake.act(th.zeros(1, 3), None, None)  # a CPU observation: the device mix is seen
        except RuntimeError as error:
            assert "device" in str(error), error
            print("a CPU tensor is refused")


def test_plan_sampling_and_update_keep_to_a_fake_cuda_device(tmp_path):
    import subprocess
    import sys

    script = "from tests.test_new_user_round5 import fake_cuda_trace; fake_cuda_trace()"
    out = subprocess.run(
        [sys.executable, "-c", script],
        cwd=tmp_path,
        env={**__import__("os").environ, "PYTHONPATH": str(REPO)},
        capture_output=True,
        text=True,
        timeout=170,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.split("\n")[:5] == [
        "plan: cuda",
        "sample: cuda",
        "update: cuda",
        "eager update: cuda",
        "a CPU tensor is refused",
    ], out.stderr[-3000:]


# -------------------------------------------------------------------- 6: the TensorBoard tags explained
def test_the_tensorboard_tags_are_explained_beside_their_list():
    usage = (REPO / "docs" / "usage.md").read_text()
    listed = usage.index("`q_scale`, `pi_log_prob`, `pi_grad_norm`")
    beside = usage[listed : listed + 2500]
    assert "`train/q_scale` is S_q" in beside
    assert "`train/prior_active` is whether S_q > `scale_threshold`" in beside
    assert "`train/pi_loss = q_loss + β·d/61·prior_loss`" in beside
