"""The fused update (:mod:`sb3_tdmpc_pc2.train_step`): the eager update's arithmetic, as one graph."""

import json
import pathlib
import shutil

import numpy as np
import pytest
import torch as th

from sb3_tdmpc_pc2 import TDMPCPC2
from sb3_tdmpc_pc2.benchmarks.synthetic import SyntheticEnv, _fill
from sb3_tdmpc_pc2.train_step import adam_groups, adam_step, clip_grads, fused_adam_supported

RECORDED = pathlib.Path(__file__).parent / "data" / "eager_figures_296cfca.json"


def _model(compile=False, **kwargs):
    th.manual_seed(0)
    np.random.seed(0)
    model = TDMPCPC2(
        SyntheticEnv(5, 2),
        learning_starts=0,
        buffer_size=4096,
        batch_size=16,
        seed=0,
        discount=0.99,
        num_samples=32,
        num_elites=4,
        num_pi_trajs=2,
        iterations=2,
        policy_kwargs=dict(latent_dim=16, mlp_dim=32, enc_dim=32, num_q=2, compile=compile),
        **kwargs,
    )
    _fill(model.replay_buffer, 200)
    return model


def _eager_figures():
    """A fixed-seed plan (stochastic and deterministic) and three eager updates."""
    model = _model()
    obs = th.linspace(-1, 1, 10).reshape(2, 5)
    th.manual_seed(1)
    stochastic = model.policy.act(obs, None, deterministic=False)
    # The recorded deterministic action is the batch's plan on the fixed seed (since issue 38 a deterministic
    # decision plans each row on it alone, tests/test_evaluation_protocol.py): the same arithmetic, recomputed so.
    policy = model.policy
    warm, keep = policy.plan_inputs(obs, stochastic.warm_start, None)
    assert policy._plan_fn is not None
    with policy._fixed_rng():
        deterministic = policy._plan_fn(policy.world_model, obs, warm, keep, policy.planner)
    deterministic = deterministic._replace(action=deterministic.mean)
    np.random.seed(2)
    th.manual_seed(2)
    model.policy.set_training_mode(True)
    stats = [model._update(16) for _ in range(3)]
    params = {name: float(p.detach().double().sum()) for name, p in model.policy.world_model.named_parameters()}
    return {
        "plan_action": stochastic.action.tolist(),
        "plan_mean": stochastic.mean.tolist(),
        "plan_std": stochastic.std.tolist(),
        "deterministic_action": deterministic.action.tolist(),
        "update_stats": {key: float(value) for key, value in stats[-1].items()},
        "param_sums": params,
    }


def test_eager_plan_and_update_equal_the_values_recorded_before_the_fused_update():
    """Recorded from commit 296cfca (before the fused update and the compiled decision) with this function."""
    recorded, now = json.loads(RECORDED.read_text()), _eager_figures()
    assert recorded.keys() == now.keys()
    for key in ("plan_action", "plan_mean", "plan_std", "deterministic_action"):
        np.testing.assert_allclose(now[key], recorded[key], rtol=0, atol=1e-6, err_msg=key)
    for key in ("update_stats", "param_sums"):
        assert now[key].keys() == recorded[key].keys()
        for name, value in recorded[key].items():
            assert now[key][name] == pytest.approx(value, rel=1e-6, abs=1e-6), (key, name)


def test_adam_step_equals_torch_adam_over_steps_with_a_changing_learning_rate():
    th.manual_seed(0)
    params = [th.randn(4, 3, requires_grad=True), th.randn(5, requires_grad=True)]
    mine = [p.detach().clone() for p in params]
    optimizer = th.optim.Adam(params, lr=1e-2, betas=(0.8, 0.99), eps=1e-5)
    shadow = th.optim.Adam([th.nn.Parameter(p) for p in mine], lr=1e-2, betas=(0.8, 0.99), eps=1e-5)
    (group,) = adam_groups(shadow)
    for step in range(5):
        grads = [th.randn_like(p) for p in params]
        for p, g in zip(params, grads, strict=True):
            p.grad = g.clone()
        for g_ in optimizer.param_groups:
            g_["lr"] = 1e-2 / (step + 1)
        optimizer.step()
        group.lr.fill_(1e-2 / (step + 1))
        with th.no_grad():
            adam_step(group, grads)
    for p, q in zip(params, group.params, strict=True):
        th.testing.assert_close(q, p.detach(), rtol=1e-6, atol=1e-7)
    for p, q in zip(params, group.params, strict=True):  # the state lives in the optimiser's own tensors
        assert shadow.state[q]["step"].item() == 5
        th.testing.assert_close(shadow.state[q]["exp_avg"], optimizer.state[p]["exp_avg"], rtol=1e-6, atol=1e-8)


def test_clip_grads_equals_clip_grad_norm():
    th.manual_seed(0)
    grads = [th.randn(3, 4) * 10, th.randn(7) * 10]
    params = [th.nn.Parameter(th.zeros_like(g)) for g in grads]
    for p, g in zip(params, grads, strict=True):
        p.grad = g.clone()
    norm = th.nn.utils.clip_grad_norm_(params, 5.0)
    clipped, total = clip_grads(grads, 5.0)
    th.testing.assert_close(total, norm)
    for p, g in zip(params, clipped, strict=True):
        th.testing.assert_close(g, p.grad)
    unclipped, _ = clip_grads(grads, 1e6)  # below the bound: unchanged
    for g, u in zip(grads, unclipped, strict=True):
        th.testing.assert_close(u, g)


@pytest.mark.parametrize("objective", ["tdmpcpc2", "tdmpc2", "awac"])
def test_fused_update_run_eagerly_equals_the_eager_update(objective):
    """Same losses, same draws in the same order, Adam as torch's: equal parameters, moments and statistics."""
    eager, fused = _model(policy_objective=objective), _model(policy_objective=objective)
    fused.policy.scale.value.fill_(3.0)  # the prior term active from the start
    eager.policy.scale.value.fill_(3.0)
    results = []
    for model, step in ((eager, eager._update), (fused, None)):
        np.random.seed(5)
        th.manual_seed(5)
        model.policy.set_training_mode(True)
        stats = []
        for _ in range(3):
            if step is not None:
                stats.append(step(16))
            else:
                data = model.replay_buffer.sample(16)
                groups = model._current_adam_groups()
                with th.no_grad():
                    stats.append(model._fused_update(data, *groups))
        results.append(stats)
    for a, b in zip(*results, strict=True):
        assert a.keys() == b.keys()
        for key in a:
            th.testing.assert_close(b[key].float(), a[key].detach().float(), rtol=1e-5, atol=1e-6, msg=key)
    for (name, p), q in zip(eager.policy.named_parameters(), fused.policy.parameters(), strict=True):
        th.testing.assert_close(q, p, rtol=1e-5, atol=1e-6, msg=name)
    for optimizer_name in ("model_optimizer", "pi_optimizer"):
        a = getattr(eager.policy, optimizer_name).state_dict()["state"]
        b = getattr(fused.policy, optimizer_name).state_dict()["state"]
        assert a.keys() == b.keys()
        for index in a:
            assert b[index]["step"].item() == a[index]["step"].item() == 3
            th.testing.assert_close(b[index]["exp_avg_sq"], a[index]["exp_avg_sq"], rtol=1e-4, atol=1e-10)


def test_fused_update_follows_replaced_optimiser_state(tmp_path):
    """After ``load`` the optimisers hold new state tensors: the fused update must use (and advance) those."""
    model = _model()
    model.policy.set_training_mode(True)
    for _ in range(2):
        data = model.replay_buffer.sample(16)
        with th.no_grad():
            model._fused_update(data, *model._current_adam_groups())
    model.save(tmp_path / "m.zip")
    loaded = TDMPCPC2.load(tmp_path / "m.zip", env=SyntheticEnv(5, 2))
    first = next(iter(loaded.policy.model_optimizer.state.values()))
    assert first["step"].item() == 2
    groups = loaded._current_adam_groups()
    assert groups[0][0].exp_avgs[0] is first["exp_avg"]
    _fill(loaded.replay_buffer, 200)
    loaded.policy.set_training_mode(True)
    with th.no_grad():
        loaded._fused_update(loaded.replay_buffer.sample(16), *groups)
    assert first["step"].item() == 3


def test_unsupported_optimiser_settings_keep_the_eager_update():
    assert fused_adam_supported(th.optim.Adam([th.nn.Parameter(th.zeros(1))]))
    assert not fused_adam_supported(th.optim.Adam([th.nn.Parameter(th.zeros(1))], weight_decay=0.1))
    assert not fused_adam_supported(th.optim.Adam([th.nn.Parameter(th.zeros(1))], amsgrad=True))
    assert not fused_adam_supported(th.optim.SGD([th.nn.Parameter(th.zeros(1))], lr=0.1))
    model = TDMPCPC2(
        SyntheticEnv(5, 2),
        learning_starts=0,
        buffer_size=500,
        batch_size=16,
        policy_kwargs=dict(
            latent_dim=16, mlp_dim=32, enc_dim=32, num_q=2, compile=True, optimizer_kwargs=dict(weight_decay=1e-3)
        ),
    )
    assert model._fused_step is None  # compiled losses, torch's Adam
    default = _model(compile=True)
    assert default._fused_step is not None


def test_fused_update_traces_as_one_graph():
    """``torch.autograd.grad``, clipping, Adam and the target update all inside: no graph break."""
    model = _model()
    model.policy.set_training_mode(True)
    data = model.replay_buffer.sample(16)
    groups = model._current_adam_groups()
    th._dynamo.reset()
    with th._dynamo.config.patch(trace_autograd_ops=True), th.no_grad():
        explanation = th._dynamo.explain(model._fused_update)(data, *groups)
    th._dynamo.reset()
    assert explanation.graph_break_count == 0, explanation.break_reasons
    assert explanation.graph_count == 1


@pytest.mark.slow
def test_compiled_decision_and_update_equal_eager():
    """The real torch.compile path (a C++ compiler is needed; skipped without one): same draws, same values."""
    if shutil.which("g++") is None and shutil.which("c++") is None:
        pytest.skip("no C++ compiler for Inductor")
    th._dynamo.reset()
    eager, compiled = _model(), _model(compile=True)
    assert compiled._fused_step is not None
    obs = th.linspace(-1, 1, 10).reshape(2, 5)
    decisions = []
    for model in (eager, compiled):
        th.manual_seed(1)
        decisions.append(model.policy.act(obs, None, deterministic=False))
    assert not compiled.policy._plan_fn.fell_back
    for a, b in zip(*decisions, strict=True):
        th.testing.assert_close(b, a, rtol=1e-5, atol=1e-5)
    warm = decisions[1].warm_start  # the previous decision's mean, with other strides than fresh zeros
    for deterministic in (False, True, True, False):  # guards skipped on repeats, recompiled when needed
        warm = compiled.policy.act(obs, warm, deterministic=deterministic).warm_start
    assert not compiled.policy._plan_fn.fell_back
    stats = []
    for model in (eager, compiled):
        np.random.seed(2)
        th.manual_seed(2)
        model.policy.set_training_mode(True)
        stats.append([model._update(16) for _ in range(3)])
    assert not compiled._fused_step.fell_back
    for a, b in zip(*stats, strict=True):
        for key in a:
            th.testing.assert_close(b[key].float(), a[key].detach().float(), rtol=1e-4, atol=1e-5, msg=key)
    for (name, p), q in zip(eager.policy.named_parameters(), compiled.policy.parameters(), strict=True):
        th.testing.assert_close(q, p, rtol=1e-4, atol=1e-6, msg=name)
    th._dynamo.reset()


def test_a_refused_trusted_call_reruns_with_guards(monkeypatch):
    """A call whose guard key matched but which Dynamo refuses without guards runs again guarded, not eagerly."""
    from sb3_tdmpc_pc2 import compile as compile_module

    calls = []
    real_run = compile_module._run

    def run(fn, args, kwargs, trace_autograd, skip_guards):
        calls.append(skip_guards)
        if skip_guards and len(calls) == 2:
            raise RuntimeError("Recompilation triggered with skip_guard_eval_unsafe stance.")
        return real_run(fn, args, kwargs, trace_autograd, skip_guards)

    monkeypatch.setattr(compile_module, "_run", run)
    monkeypatch.setattr(compile_module.th, "compile", lambda fn, **kwargs: lambda *a: fn(*a))  # no Inductor here
    doubled = compile_module.maybe_compile(lambda x: 2 * x, True, guard_key=lambda x: x.shape)
    x = th.ones(3)
    for _ in range(3):
        th.testing.assert_close(doubled(x), 2 * x)
    assert calls == [False, True, False, True] and not doubled.fell_back


def test_a_cache_lock_timeout_retries_the_compile_instead_of_staying_eager(monkeypatch):
    """Seen in a real run: a suspended process held Inductor's cache lock, the other's compile timed out and it
    trained eagerly (2-3x slower) for the rest of its run. A lock timeout is transient: compile again."""
    from sb3_tdmpc_pc2 import compile as compile_module

    attempts = []

    def flaky_compile(fn, **kwargs):
        def run(*args):
            attempts.append(len(attempts))
            if len(attempts) == 1:
                raise RuntimeError(
                    "Timeout: The file lock '/tmp/torchinductor_x/locks/abc.lock' could not be acquired."
                )
            return fn(*args)

        return run

    monkeypatch.setattr(compile_module.th, "compile", flaky_compile)
    doubled = compile_module.maybe_compile(lambda x: 2 * x, True)
    x = th.ones(3)
    with pytest.warns(UserWarning, match="cache lock"):
        th.testing.assert_close(doubled(x), 2 * x)  # this call eagerly
    th.testing.assert_close(doubled(x), 2 * x)  # the next compiled again
    assert attempts == [0, 1] and not doubled.fell_back

    def always_locked(fn, **kwargs):
        def run(*args):
            raise RuntimeError("Timeout: The file lock 'x.lock' could not be acquired.")

        return run

    monkeypatch.setattr(compile_module.th, "compile", always_locked)
    stuck = compile_module.maybe_compile(lambda x: 2 * x, True)
    with pytest.warns(UserWarning):
        for _ in range(compile_module.MAX_LOCK_TIMEOUTS + 1):
            th.testing.assert_close(stuck(x), 2 * x)
    assert stuck.fell_back  # gives up after MAX_LOCK_TIMEOUTS
