"""Packed seeds: a packed update and plan equal P separate ones, packed seeds are ordinary models, compare --pack."""

import copy
import json
from pathlib import Path

import numpy as np
import pytest
import torch as th

from sb3_tdmpc_pc2 import TDMPC2, TDMPCPC2
from sb3_tdmpc_pc2.lockstep import Lockstep, LockstepError
from sb3_tdmpc_pc2.packing import PackingError, SeedPack
from sb3_tdmpc_pc2.policy import planned_action

TINY = dict(
    batch_size=16,
    horizon=3,
    num_samples=32,
    num_elites=4,
    num_pi_trajs=2,
    iterations=2,
    learning_starts=50,
    policy_kwargs=dict(latent_dim=16, mlp_dim=32, enc_dim=32, num_q=2, compile=False),
)


def tiny_models(algo: type, count: int, steps: int = 80, **overrides) -> list:
    """``count`` tiny models of seeds 0.., each trained ``steps`` steps alone (a filled buffer, a few updates)."""
    models = []
    for seed in range(count):
        model = algo("TDMPCPolicy", "Pendulum-v1", seed=seed, **{**TINY, **overrides})
        model.learn(steps)
        models.append(model)
    return models


def policy_tensors(model) -> dict[str, th.Tensor]:
    """Every tensor of a model's policy and optimisers (Adam's moments: the update's gradients)."""
    tensors = {f"policy.{k}": v for k, v in model.policy.state_dict().items()}
    for name in ("model_optimizer", "pi_optimizer"):
        optimizer = getattr(model.policy, name)
        for index, param in enumerate(p for group in optimizer.param_groups for p in group["params"]):
            for key, value in optimizer.state[param].items():
                tensors[f"{name}.{index}.{key}"] = value
    return tensors


@pytest.mark.parametrize("algo", [TDMPCPC2, TDMPC2])
def test_packed_update_equals_separate_updates(algo):
    models = tiny_models(algo, 3)
    singles = [copy.deepcopy(model) for model in models]
    pack = SeedPack(models, randomness="same")  # every seed the draws a single model makes from the same state
    rng = np.random.default_rng(0)
    for update in range(3):
        np.random.seed(int(rng.integers(1 << 30)))
        batches = [model.replay_buffer.sample(16) for model in models]
        th.manual_seed(100 + update)
        packed_stats = pack.update(batches)
        for seed, single in enumerate(singles):
            th.manual_seed(100 + update)
            single.policy.set_training_mode(True)
            single.replay_buffer.sample = lambda batch_size, env=None, data=batches[seed]: data
            stats = single._update(16)
            assert stats.keys() == packed_stats[seed].keys()
            for key, value in stats.items():  # losses, gradient norms, S_q, pi's log-likelihood
                assert th.allclose(value.float(), packed_stats[seed][key].float(), rtol=1e-5, atol=1e-5), key
            # parameters, Adam's moments (exp_avg is (1 - beta1) * the clipped gradient after the first update)
            mine, theirs = policy_tensors(single), policy_tensors(models[seed])
            assert mine.keys() == theirs.keys()
            for key, value in mine.items():
                if value.dtype.is_floating_point:
                    assert th.allclose(value, theirs[key], rtol=1e-5, atol=1e-5), (update, seed, key)
    assert models[0].policy.model_optimizer.state  # the models' own optimisers hold the stacked state's slices


def test_packed_plan_equals_separate_plans():
    models = tiny_models(TDMPCPC2, 3)
    for model in models:
        # float64: in float32 the batched products' other summation order can flip a near-tie of two samples' values
        # at the elite cut (the plan then differs by far more than the rounding), as for some models it does
        model.policy.double()
    pack = SeedPack(models, randomness="same")
    obs = th.randn(3, 2, 3, dtype=th.float64)
    warm = th.randn(3, 2, 3, 1, dtype=th.float64).clamp(-1, 1)
    keep = th.tensor([1.0, 0.0], dtype=th.float64).reshape(1, 2, 1, 1).expand(3, 2, 1, 1).contiguous()
    th.manual_seed(7)
    packed = pack.plan(obs, warm, keep)
    for seed, model in enumerate(models):
        th.manual_seed(7)
        alone = planned_action(model.policy.world_model, obs[seed], warm[seed], keep[seed], model.planner_config)
        for field, value in zip(alone, packed, strict=True):
            assert th.allclose(field, value[seed], atol=1e-12)


def test_a_pack_of_one_equals_todays_path():
    (model,) = tiny_models(TDMPCPC2, 1)
    single = copy.deepcopy(model)
    pack = SeedPack([model])  # the default randomness="different": one seed draws as a single model does
    obs = th.randn(1, 1, 3)
    th.manual_seed(9)
    decision = pack.plan(obs, th.zeros(1, 1, 3, 1), None)
    th.manual_seed(9)
    alone = single.policy.act(obs[0])
    for field, value in zip(alone, decision, strict=True):
        assert th.allclose(field, value[0], atol=1e-6)
    np.random.seed(3)
    data = model.replay_buffer.sample(16)
    th.manual_seed(5)
    packed = pack.update([data])[0]
    th.manual_seed(5)
    single.policy.set_training_mode(True)
    single.replay_buffer.sample = lambda batch_size, env=None: data
    stats = single._update(16)
    for key, value in stats.items():
        assert th.allclose(value.float(), packed[key].float(), rtol=1e-5, atol=1e-6), key


def test_models_of_other_settings_are_not_packed():
    first = TDMPCPC2("TDMPCPolicy", "Pendulum-v1", seed=0, **TINY)
    other = TDMPCPC2("TDMPCPolicy", "Pendulum-v1", seed=1, **{**TINY, "batch_size": 8})
    with pytest.raises(PackingError, match="batch_size differs"):
        SeedPack([first, other])
    nominal = TDMPCPC2("TDMPCPolicy", "Pendulum-v1", seed=1, nominal_policy_prob=0.5, **TINY)
    with pytest.raises(PackingError, match="nominal_policy_prob"):
        SeedPack([nominal, copy.deepcopy(nominal)])


def packed_learn(steps: int, tmp_path: Path, learning_starts=(50, 50)) -> list:
    pack = Lockstep(2)

    def job(seed: int):
        def learn():
            model = TDMPCPC2(
                "TDMPCPolicy", "Pendulum-v1", seed=seed, **{**TINY, "learning_starts": learning_starts[seed]}
            )
            pack.join(seed, model)
            return model.learn(steps)

        return learn

    return pack.run([job(0), job(1)])


def test_a_packed_learn_gives_ordinary_models_and_repeats(tmp_path):
    models = packed_learn(120, tmp_path)
    again = packed_learn(120, tmp_path)
    alone = TDMPCPC2("TDMPCPolicy", "Pendulum-v1", seed=0, **TINY).learn(120)
    assert [m.num_timesteps for m in models] == [120, 120]
    assert [m._n_updates for m in models] == [alone._n_updates] * 2  # the burst, then one update per step
    for model, repeat in zip(models, again, strict=True):  # a packed run repeats exactly
        for key, value in model.policy.state_dict().items():
            assert th.equal(value, repeat.policy.state_dict()[key]), key
    first, second = (m.policy.world_model.pi[0].weight for m in models)
    assert not th.equal(first, second)  # two seeds, two models
    alone.save(tmp_path / "alone.zip")
    models[1].save(tmp_path / "seed1.zip")
    # a packed seed's file holds its own tensors only (a view would drag in every seed's)
    assert (tmp_path / "seed1.zip").stat().st_size < 1.2 * (tmp_path / "alone.zip").stat().st_size
    loaded = TDMPCPC2.load(tmp_path / "seed1.zip", env="Pendulum-v1")
    for key, value in models[1].policy.state_dict().items():
        assert th.equal(value, loaded.policy.state_dict()[key]), key
    loaded.learn(20, reset_num_timesteps=False)  # continues alone
    assert loaded.num_timesteps == 140


def test_seeds_whose_calls_do_not_line_up_stop_with_a_clear_error(tmp_path):
    with pytest.raises(LockstepError, match="do not line up"):
        packed_learn(80, tmp_path, learning_starts=(50, 60))


def test_compare_pack_leaves_the_folders_of_an_unpacked_grid(tmp_path, capsys):
    pytest.importorskip("rliable")
    from test_compare import TINY_SAC, TINY_TDMPC

    from sb3_tdmpc_pc2.experiments.compare import main

    conf = tmp_path / "conf"
    conf.mkdir()
    (conf / "tdmpcpc2.yml").write_text(TINY_TDMPC)
    (conf / "sac.yml").write_text(TINY_SAC)

    def grid(out: Path, *extra: str) -> None:
        args = ["--env", "Pendulum-v1", "--seeds", "2", "--timesteps", "300", "--eval-freq", "150"]
        args += ["--eval-episodes", "1", "--save-freq", "100", "--out", str(out), "--conf-dir", str(conf)]
        main([*args, "--backend", "local", "--num-cpus", "2", "--bootstrap-reps", "20", *extra])

    grid(tmp_path / "packed", "--algos", "tdmpcpc2", "sac", "--pack", "2", "--fault-at", "tdmpcpc2:1:250")
    assert "the runs of sac run unpacked: sac is not of the TD-MPC family" in capsys.readouterr().out
    grid(tmp_path / "alone", "--algos", "tdmpcpc2")

    def files(root: Path) -> set[str]:
        return {str(p.relative_to(root)) for p in root.glob("runs/tdmpcpc2/seed_*/**/*") if p.is_file()}

    assert files(tmp_path / "packed") == files(tmp_path / "alone")
    for seed in (0, 1):
        run = tmp_path / "packed" / "runs" / "tdmpcpc2" / f"seed_{seed}"
        info = json.loads((run / "run.json").read_text())
        # the pack's process was killed at step 250 and retried: both seeds resumed from their checkpoint at 200
        assert info["done"] and [a["start_step"] for a in info["attempts"]] == [0, 200]
        assert all(
            a["pack"] == {"size": 2, "index": seed, "runs": ["tdmpcpc2/seed_0", "tdmpcpc2/seed_1"]}
            for a in info["attempts"]
        )
        rows = (run / "evaluations.csv").read_text().splitlines()
        assert [int(r.split(",")[0]) for r in rows[1:]] == [150, 300]
        model = TDMPCPC2.load(run / "final_model.zip", env="Pendulum-v1")
        assert model.num_timesteps == 300
        assert "q_loss" in (run / "stdout.log").read_text()  # each seed's own training log
    for seed in (0, 1):
        assert json.loads((tmp_path / "packed" / "runs" / "sac" / f"seed_{seed}" / "run.json").read_text())["done"]


def test_the_prepared_gpu_script_runs_at_the_cpu_configuration(tmp_path):
    from sb3_tdmpc_pc2.benchmarks.gpu_packing import main

    out = tmp_path / "gpu.json"
    args = ["--device", "cpu", "--model-size", "cpu", "--packs", "2", "--learn-steps", "0", "--calls", "1"]
    result = main([*args, "--repeats", "1", "--out", str(out)])
    assert result["device"] == "cpu" and set(result) >= {"unpacked", "packed_2"}
    assert result["packed_2"]["update_ms_per_seed"] > 0 and json.loads(out.read_text()) == result
