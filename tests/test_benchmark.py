"""The canonical FLOP model against a hand count, and a smoke run of
``python -m sb3_tdmpc_pc2.benchmarks.benchmark``."""

import json
import os
import subprocess

import pytest
import torch as th

from sb3_tdmpc_pc2 import world_model
from sb3_tdmpc_pc2.benchmarks import benches, benchmark, children, report, synthetic
from sb3_tdmpc_pc2.benchmarks.flops import NetworkShapes, backward_flops, forward_flops, plan_flops, update_flops
from sb3_tdmpc_pc2.layers import EnsembleMLP
from sb3_tdmpc_pc2.planner import PlannerConfig
from sb3_tdmpc_pc2.world_model import ModelSize, WorldModel

# obs 10, action 3, latent 16, mlp 32, enc 24, 2 encoder layers, 2 Q heads, 5 bins
TINY = ModelSize(enc_dim=24, mlp_dim=32, latent_dim=16, num_enc_layers=2, num_q=2)
OBS, ACT, BINS = 10, 3, 5
# Hand count of the multiply-adds of one row through each network.
ENC = 10 * 24 + 24 * 16  # 624
DYN = 19 * 32 + 32 * 32 + 32 * 16  # 2144
REW = 19 * 32 + 32 * 32 + 32 * 5  # 1792
PI = 16 * 32 + 32 * 32 + 32 * 6  # 1728
Q = REW  # same shape as the reward network


def test_shapes_match_the_built_model():
    shapes = NetworkShapes.from_sizes(OBS, ACT, TINY, BINS)
    nets = (shapes.encoder, shapes.dynamics, shapes.reward, shapes.pi, shapes.q)
    assert [sum(i * o for i, o in net) for net in nets] == [ENC, DYN, REW, PI, Q]
    for size, (obs, act) in [(TINY, (OBS, ACT)), (world_model.MODEL_SIZES[5], (151, 61))]:
        model = WorldModel(obs, act, size, num_bins=BINS if size is TINY else 101)
        weights = sum(m.weight.numel() for m in model.modules() if isinstance(m, th.nn.Linear))
        weights += sum(w.numel() for w in model.q_ensemble.weights)
        assert NetworkShapes.from_world_model(model).num_weights == weights
        assert isinstance(model.q_ensemble, EnsembleMLP)


def test_forward_backward_convention():
    layers = ((4, 8), (8, 2))
    assert forward_flops(layers, 3) == 3 * 2 * (32 + 16)
    assert backward_flops(layers, 3) == 2 * forward_flops(layers, 3)
    assert backward_flops(layers, 3, first_input_grad=False) == 3 * 2 * (32 + 16) + 3 * 2 * 16
    assert backward_flops(layers, 3, weight_grad=False) == forward_flops(layers, 3)


def test_plan_flops_hand_count():
    shapes = NetworkShapes.from_sizes(OBS, ACT, TINY, BINS)
    config = PlannerConfig(horizon=3, iterations=6, num_samples=512, num_pi_trajs=24, num_elites=64)
    per_env = 2 * (ENC + 24 * (3 * PI + 2 * DYN) + 6 * 512 * (3 * (DYN + REW) + PI + 2 * Q))
    assert plan_flops(shapes, config) == per_env
    assert plan_flops(shapes, config, n_envs=8) == 8 * per_env


def test_update_flops_hand_count():
    shapes = NetworkShapes.from_sizes(OBS, ACT, TINY, BINS)
    b, hb = 256, 3 * 256
    targets = hb * (ENC + PI + 2 * Q)  # no-grad encoder of s_1..s_H, pi and 2 target heads
    encoder = b * (ENC + ENC + 24 * 16)  # forward, weight grads, input grad of the second layer only
    rollout = hb * 3 * (DYN + REW)
    value = 2 * hb * 3 * Q  # every head (num_q = 2 here)
    policy = hb * (3 * PI - 16 * 32) + 2 * hb * 2 * Q  # pi fwd+bwd (no grad into latents); frozen Q fwd + input grad
    assert update_flops(shapes, batch_size=b, horizon=3) == 2 * (targets + encoder + rollout + value + policy)


TINY_ARGS = ["--quick", "--threads", "1", "--sizes", "1", "--dims", "6x2", "--n-envs", "1", "2", "--batch-size", "8"]


@pytest.fixture
def tiny_preset(monkeypatch):
    tiny = ModelSize(enc_dim=16, mlp_dim=16, latent_dim=8, num_enc_layers=2, num_q=2)
    monkeypatch.setitem(world_model.MODEL_SIZES, 1, tiny)
    yield
    th.set_num_threads(1)


def test_smoke_json_last_line(tiny_preset, capsys, tmp_path):
    md = tmp_path / "BENCHMARKS.md"
    md.write_text("# Benchmarks\n\n## DMControl wrapper overhead\n\nkept\n")
    results = benchmark.main([*TINY_ARGS, "--skip-learn", "--machine", "two-core VM, quiet", "--markdown", str(md)])
    last = capsys.readouterr().out.strip().splitlines()[-1]
    data = json.loads(last)
    assert data == json.loads(json.dumps(results, sort_keys=True))
    config = data["configs"]["1M_6x2"]
    for key in (
        "plan_ms_n1",
        "plan_ratio_n1",
        "plan_ms_n2",
        "plan_ratio_n2",
        "update_ms",
        "update_ratio",
        "plan_gflop",
        "update_gflop",
    ):
        assert config[key] > 0, key
    for key in ("plan_ms", "plan_ratio", "update_ms", "update_ratio", "matmul_gflops", "peak_rss_mb", "load_average"):
        assert key in data, key
    assert data["buffer_bytes_per_step"]["6x2"] == 4 * (6 + 3 * 2 + 1) + 2
    assert data["buffer_1m_within_1p4gb"]["6x2"]
    text = md.read_text()
    assert text.index(report.SECTION_TITLE) < text.index("## DMControl wrapper overhead") and "kept" in text
    assert "--machine 'two-core VM, quiet'" in text  # the command line can be pasted back into a shell
    report.write_markdown(str(md), results, "again")  # regenerates in place, once
    text = md.read_text()
    assert text.count(report.MARK_START) == 1 and "again" in text and "kept" in text


def test_learn_steps_per_second(tiny_preset):
    figures = benches.bench_learn(1, steps=4, device=th.device("cpu"), seed_steps=10, warmup=1)
    assert figures["steps_per_s"] > 0 and figures["plan_ms"] > 0 and figures["update_ms"] > 0
    # plan and update are timed inside the same steps: their share of the wall time is at most 1
    assert 0 < figures["plan_update_share"] <= 1
    assert figures["fraction_of_bound"] == pytest.approx(
        figures["steps_per_s"] * (figures["plan_ms"] + figures["update_ms"]) / 1e3
    )


def test_h1hand_buffer_fits_the_papers_figure():
    nbytes = synthetic.buffer_bytes_per_step(151, 61)
    assert nbytes == 4 * (151 + 3 * 61 + 1) + 2 and nbytes * 1e6 <= synthetic.BUFFER_LIMIT_BYTES


def test_learn_figures_set_against_the_same_runs_plan_and_update(tiny_preset, tmp_path):
    md = tmp_path / "BENCHMARKS.md"
    results = benchmark.main(
        [
            "--quick",
            "--threads",
            "1",
            "--sizes",
            "1",
            "--dims",
            "5x1",
            "--n-envs",
            "1",
            "--batch-size",
            "8",
            "--markdown",
            str(md),
        ]
    )
    learn = results["learn"]
    assert set(learn) == {"1M_cartpole-swingup", "cpu-demo_cartpole-swingup"}
    for key, entry in learn.items():
        plan_update = results["configs"][key.replace("cartpole-swingup", "5x1")]
        assert entry["isolated_plan_update_ms"] == pytest.approx(plan_update["plan_ms_n1"] + plan_update["update_ms"])
        assert entry["plan_update_bound"] == pytest.approx(1e3 / (entry["plan_ms"] + entry["update_ms"]))
        assert entry["fraction_of_bound"] == pytest.approx(entry["steps_per_s"] / entry["plan_update_bound"])
    for config in results["configs"].values():
        assert config["plan_layer_ratio_n1"] > 0 and config["update_layer_ratio"] > 0
    assert "| `cpu-demo_cartpole-swingup` |" in md.read_text()


def test_peak_rss_of_learn_with_a_full_buffer_in_a_fresh_process():
    memory = children.learn_peak_rss_mb(1, 6, 2, 3000, threads=1)
    assert memory["buffer_bytes_per_step"] == 4 * (6 + 3 * 2 + 1) + 2
    assert memory["peak_rss_mb"] > memory["buffer_gb"] * 1e3


def test_cpu_small_row_eager_with_its_learn_figure():
    row = benches.bench_cpu_small((5, 1), th.device("cpu"), repeats=1, warmup=0, learn_steps=3, modes=(False,))
    assert row["plan_ms_eager"] > 0 and row["update_ms_eager"] > 0 and "reference_plan_ms" not in row
    assert 0 < row["learn_plan_update_share"] <= 1 and row["learn_steps_per_s"] > 0
    text = "\n".join(report.cpu_small_rows({"5x1": row}))
    assert "| `5x1` eager |" in text and "| `cartpole-swingup` |" in text and "compiled" not in text.split("\n")[2]


def test_reference_agent_configuration_and_path_errors(tmp_path):
    from sb3_tdmpc_pc2.benchmarks.reference_agent import find_reference_package, reference_config

    settings = dict(
        latent_dim=32,
        mlp_dim=64,
        enc_dim=64,
        num_enc_layers=2,
        num_q=2,
        batch_size=64,
        horizon=3,
        iterations=3,
        num_samples=64,
        num_elites=8,
        num_pi_trajs=4,
    )
    # the reference adds 2 iterations itself for action_dim >= 20: both agents then plan with 3
    assert reference_config(151, 61, settings).iterations == 1
    assert reference_config(5, 1, settings).iterations == 3
    cfg = reference_config(5, 1, settings)
    assert cfg.obs_shape == {"state": (5,)} and cfg.bin_size == pytest.approx(0.2) and cfg.actor_mode == "residual"
    with pytest.raises(ValueError, match="tdmpc_square_public"):
        find_reference_package(tmp_path)
    (tmp_path / "tdmpc_square" / "tdmpc_square").mkdir(parents=True)
    (tmp_path / "tdmpc_square" / "tdmpc_square" / "tdmpc_square.py").write_text("")
    assert find_reference_package(tmp_path) == tmp_path / "tdmpc_square"


def _assert_provenance(data, command):
    from sb3_tdmpc_pc2.benchmarks import machine

    assert set(machine.PROVENANCE_KEYS) <= set(data)
    assert data["command"] == command and data["torch"] == th.__version__
    assert data["cpu_model"] == machine.cpu_model() and data["cpu_cores"] == os.cpu_count()
    commit, dirty = machine.git_commit()
    assert (data["commit"], data["dirty"]) == (commit, dirty)


def test_provenance_names_the_commit_the_machine_torch_and_the_command():
    from sb3_tdmpc_pc2.benchmarks import machine

    data = machine.provenance("python -m sb3_tdmpc_pc2.benchmarks.packing --steps 5")
    assert set(data) == set(machine.PROVENANCE_KEYS)
    _assert_provenance(data, "python -m sb3_tdmpc_pc2.benchmarks.packing --steps 5")
    assert data["machine"] == f"{data['cpu_model']}, {data['cpu_cores']} cores"
    head = subprocess.run(["git", "-C", str(machine.CHECKOUT), "rev-parse", "HEAD"], capture_output=True, text=True)
    if head.returncode == 0:  # a checkout: its HEAD; outside one no commit is guessed
        assert data["commit"] == head.stdout.strip() and isinstance(data["dirty"], bool)
        # a folder inside the checkout is not a checkout of its own (an installed package in a venv inside one)
        assert machine.git_commit(machine.CHECKOUT / "sb3_tdmpc_pc2") == (None, None)
    else:
        assert data["commit"] is None and data["dirty"] is None
    assert machine.command_line("m", ["--machine", "two cores, quiet"]) == "python -m m --machine 'two cores, quiet'"


def test_every_benchmark_json_records_its_provenance(monkeypatch, tmp_path, capsys):
    """The JSON of each benchmark tool, its measurements stubbed (no timing runs)."""
    from sb3_tdmpc_pc2.benchmarks import gpu_packing, packing, profile_small

    def child(env_id, mode, size, steps, warmup, warm_cache):
        figures = dict.fromkeys(("env_steps_per_s_per_core", "first_planned_step_s", "plan_ms_per_seed_step"), 1.0)
        chunks = {"training_chunks_env_steps_per_s": [1.0] * 5, "training_median_env_steps_per_s": 1.0}
        return {"env": env_id, "mode": mode, "P": size, "steps_per_seed": steps, **chunks, **figures}

    monkeypatch.setattr(packing, "_child", lambda *args: {**child(*args), "update_ms_per_seed_step": 1.0})
    out = tmp_path / "packing.json"
    argv = ["--envs", "cartpole-swingup", "--packs", "2", "--out", str(out)]
    assert packing.main(argv) == json.loads(out.read_text())
    rows = json.loads(out.read_text())
    assert [(row["mode"], row["P"]) for row in rows] == [("unpacked", 1), ("packed", 2)]
    for row in rows:
        _assert_provenance(row, "python -m sb3_tdmpc_pc2.benchmarks.packing " + " ".join(argv))

    monkeypatch.setattr(gpu_packing, "run", lambda *args: {"device": "NVIDIA H100", "unpacked": {}})
    out = tmp_path / "gpu.json"
    result = gpu_packing.main(["--out", str(out)])
    assert json.loads(out.read_text()) == result and result["device"] == "NVIDIA H100"
    _assert_provenance(result, f"python -m sb3_tdmpc_pc2.benchmarks.gpu_packing --out {out}")

    monkeypatch.setattr(profile_small, "profile", lambda *args: {"plan": {"matmul ms": 1.0}})
    profile_small.main(["--steps", "10"])
    data = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert data["plan"] == {"matmul ms": 1.0}
    _assert_provenance(data, "python -m sb3_tdmpc_pc2.benchmarks.profile_small --steps 10")

    stub = {"device": "cpu", "machine": "two cores, quiet", "torch": th.__version__}
    monkeypatch.setattr(benchmark, "run", lambda args: dict(stub))
    benchmark.main(["--machine", "two cores, quiet"])
    data = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert data["machine"] == "two cores, quiet"  # --machine's label stays; the CPU is in cpu_model, cpu_cores
    _assert_provenance(data, "python -m sb3_tdmpc_pc2.benchmarks.benchmark --machine 'two cores, quiet'")


def test_packing_table_of_saved_rows_with_the_windows_tail(tmp_path, capsys):
    from sb3_tdmpc_pc2.benchmarks import packing

    figures = dict(plan_ms_per_seed_step=2.0, update_ms_per_seed_step=5.0, first_planned_step_s=50.0)
    row = dict(env="h1hand-run", mode="unpacked", P=1, steps_per_seed=1000, env_steps_per_s_per_core=50.0, **figures)
    row |= dict(training_chunks_env_steps_per_s=[100.0] * 5, training_median_env_steps_per_s=100.0)
    packed = row | dict(mode="packed", P=2, env_steps_per_s_per_core=40.0)  # 50 s window, 20 s of chunks
    assert packing.tail_seconds(row) == pytest.approx(20.0 - 10.0) and packing.tail_seconds(packed) == 30.0
    (tmp_path / "rows.json").write_text(json.dumps([row, packed]))
    assert packing.main(["--table", str(tmp_path / "rows.json")]) == [row, packed]  # no measurement
    lines = capsys.readouterr().out.splitlines()
    assert lines[-2:] == [
        "| h1hand-run | unpacked | 50.0 | 1.00 | 100.0 | 2.00 | 5.00 | 50 | 10.0 |",
        "| h1hand-run | packed P = 2 | 40.0 | 0.80 | 100.0 | 2.00 | 5.00 | 50 | 30.0 |",
    ]
