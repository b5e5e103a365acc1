"""``policy_kwargs=dict(q_dropout=...)``: when the Q heads drop units (issue 44).

``"train"`` (default): only the online heads, only in training mode. ``"always"``: the online and the target
heads at every call, as the reference's Q ensemble (whose functional copy of the first head no ``train()``/
``eval()`` reaches).
"""

import numpy as np
import pytest
import torch as th

from sb3_tdmpc_pc2 import TDMPC2, TDMPCPC2
from sb3_tdmpc_pc2.config_files import raw_entry
from sb3_tdmpc_pc2.packing import pack_incompatibilities
from sb3_tdmpc_pc2.policy import planned_action
from sb3_tdmpc_pc2.world_model import WorldModel, resolve_model_size


def _world_model(q_dropout: str) -> WorldModel:
    th.manual_seed(0)
    size = resolve_model_size(1, latent_dim=16, mlp_dim=32, enc_dim=32, num_q=2)
    model = WorldModel(6, 2, size, dropout=0.25, q_dropout=q_dropout)
    with th.no_grad():  # non-zero output layers, so that a dropped unit changes Q
        for ensemble in (model.q_ensemble, model.target_q_ensemble):
            ensemble.weights[-1].normal_(0, 0.3)
    return model.train(False)


def _q(model: WorldModel, z: th.Tensor, a: th.Tensor, target: bool, seed: int) -> th.Tensor:
    th.manual_seed(seed)
    return model.q_logits(z, a, target=target)


@pytest.mark.parametrize("target", [False, True])
def test_always_drops_in_eval_mode_with_the_draws_of_training_mode(target):
    always, train = _world_model("always"), _world_model("train")
    z, a = th.randn(8, 16), th.rand(8, 2) * 2 - 1
    # "train" in eval mode: no dropout, every call the same
    assert th.equal(_q(train, z, a, target, seed=1), _q(train, z, a, target, seed=2))
    # "always" in eval mode: two calls with different draws differ ...
    dropped = _q(always, z, a, target, seed=1)
    assert not th.allclose(dropped, _q(always, z, a, target, seed=2))
    # ... and each is the training-mode forward pass of the same weights with the same draws
    ensemble = train.target_q_ensemble if target else train.q_ensemble
    ensemble.train(True)
    assert th.equal(dropped, _q(train, z, a, target, seed=1))


def test_under_train_the_target_heads_never_drop_and_the_online_heads_drop_in_training_mode():
    model = _world_model("train").train(True)
    z, a = th.randn(8, 16), th.rand(8, 2) * 2 - 1
    assert th.equal(_q(model, z, a, True, seed=1), _q(model, z, a, True, seed=2))
    assert not th.allclose(_q(model, z, a, False, seed=1), _q(model, z, a, False, seed=2))


def test_the_planner_plans_with_dropping_heads_under_always():
    always, train = _world_model("always"), _world_model("train")
    obs, warm = th.randn(3, 6), th.zeros(3, 3, 2)
    config = TDMPC2("TDMPCPolicy", "Pendulum-v1", horizon=3, num_samples=16, num_elites=4, num_pi_trajs=2).policy
    planner = config.planner

    def plan(model: WorldModel, seed: int) -> th.Tensor:
        th.manual_seed(seed)
        return planned_action(model, obs, warm, None, planner).mean

    train.q_ensemble.train(True)  # the same draws, the train-mode model's heads forced to drop
    train.target_q_ensemble.train(True)
    assert th.equal(plan(always, 4), plan(train, 4))
    train.q_ensemble.train(False)
    train.target_q_ensemble.train(False)
    assert not th.equal(plan(always, 4), plan(train, 4))


def test_an_unknown_q_dropout_is_a_clear_error(tiny_kwargs):
    tiny_kwargs["policy_kwargs"]["q_dropout"] = "sometimes"
    with pytest.raises(ValueError, match=r"q_dropout must be 'train' .* or 'always' .* got 'sometimes'"):
        TDMPCPC2("TDMPCPolicy", "Pendulum-v1", **tiny_kwargs)


def test_q_dropout_is_saved_and_loaded_with_the_model(tmp_path, tiny_kwargs):
    tiny_kwargs["policy_kwargs"]["q_dropout"] = "always"
    model = TDMPCPC2("TDMPCPolicy", "Pendulum-v1", **tiny_kwargs)
    assert TDMPCPC2("TDMPCPolicy", "Pendulum-v1").policy.q_dropout == "train"  # the default
    model.save(tmp_path / "model.zip")
    loaded = TDMPCPC2.load(tmp_path / "model.zip")
    assert loaded.policy.q_dropout == "always"
    world_model = loaded.policy.world_model
    assert world_model.q_ensemble.dropout_always and world_model.target_q_ensemble.dropout_always


def test_models_of_either_q_dropout_are_not_packed_together(tiny_kwargs):
    models = [TDMPCPC2("TDMPCPolicy", "Pendulum-v1", seed=seed, **tiny_kwargs) for seed in range(2)]
    assert pack_incompatibilities(models) == []
    tiny_kwargs["policy_kwargs"]["q_dropout"] = "always"
    models.append(TDMPCPC2("TDMPCPolicy", "Pendulum-v1", **tiny_kwargs))
    assert any("'always'" in reason for reason in pack_incompatibilities(models))


def test_a_tiny_always_model_learns_and_its_rollout_acts(tiny_kwargs):
    tiny_kwargs["policy_kwargs"]["q_dropout"] = "always"
    model = TDMPC2("TDMPCPolicy", "Pendulum-v1", seed=0, **tiny_kwargs)
    model.learn(150)
    action, _ = model.predict(np.zeros(3, dtype=np.float32), deterministic=True)
    assert action.shape == (1,) and np.all(np.abs(action) <= 2.0)


def test_the_zoo_variant_is_tdmpc2_with_always_and_nothing_else_changed():
    from sb3_tdmpc_pc2.config_files import config_dir

    folder = config_dir() / "cpu_small"
    variant = raw_entry(folder / "tdmpc2_qdrop_always.yml", "quadruped-walk")
    base = raw_entry(folder / "tdmpc2.yml", "quadruped-walk")
    assert variant.pop("policy_kwargs") == base.pop("policy_kwargs").replace(")", ", q_dropout='always')")
    assert variant == base
