"""Each hot-path optimisation returns the values of the straightforward computation (tolerance 1e-5)."""

import math

import pytest
import torch as th
import torch.nn.functional as F

from sb3_tdmpc_pc2 import layers
from sb3_tdmpc_pc2.layers import EnsembleMLP, mish
from sb3_tdmpc_pc2.math import simnorm, two_hot_inv
from sb3_tdmpc_pc2.planner import PlannerConfig, estimate_value, estimate_value_fast, plan
from sb3_tdmpc_pc2.world_model import WorldModel, resolve_model_size

TOL = dict(atol=1e-5, rtol=1e-5)


@pytest.fixture
def world_model():
    th.manual_seed(0)
    model = WorldModel(7, 3, resolve_model_size(1, latent_dim=32, mlp_dim=48, enc_dim=40, num_q=4)).eval()
    with th.no_grad():  # non-trivial reward and Q heads
        model.reward[-1].weight.normal_(0, 0.3)
        for weight in model.q_ensemble.weights:
            weight.normal_(0, 0.3)
    return model


def test_mish_forward_and_backward_equal_torch():
    x = (th.randn(4096) * 8).requires_grad_()
    reference = x.detach().clone().requires_grad_()
    mish(x).sum().backward()
    F.mish(reference).sum().backward()
    th.testing.assert_close(mish(x.detach()), F.mish(x.detach()), **TOL)
    th.testing.assert_close(x.grad, reference.grad, **TOL)


def test_simnorm_equals_grouped_softmax():
    x = th.randn(6, 64) * 5
    th.testing.assert_close(simnorm(x, 8), F.softmax(x.reshape(6, 8, 8), dim=-1).reshape(6, 64), **TOL)


def test_ensemble_equals_separate_mlps():
    th.manual_seed(1)
    ensemble = EnsembleMLP(3, 10, [16, 16], 5).eval()
    with th.no_grad():
        for p in ensemble.parameters():
            p.normal_(0, 0.5)
    x = th.randn(2, 7, 10)

    def member(i):
        h = x
        for layer in range(3):
            h = h @ ensemble.member_weight(layer, i) + ensemble.biases[layer][i, 0]
            if layer < 2:
                h = F.layer_norm(h, (16,), ensemble.ln_weights[layer][i, 0], ensemble.ln_biases[layer][i, 0])
                h = F.mish(h)
        return h

    plain = th.stack([member(i) for i in range(3)])
    th.testing.assert_close(ensemble(x), plain, **TOL)
    heads = th.tensor([2, 0])
    th.testing.assert_close(ensemble(x, heads), plain[heads], **TOL)


def test_rollout_step_equals_dynamics_and_reward(world_model):
    z, a = th.randn(5, 9, 32).softmax(-1), th.rand(5, 9, 3) * 2 - 1
    weights = world_model.rollout_weights()
    next_z, reward = world_model.rollout_step(z, a, weights)
    th.testing.assert_close(next_z, world_model.next(z, a), **TOL)
    th.testing.assert_close(reward, world_model.reward_value(z, a), **TOL)
    # A shared start state: its latent half computed once, broadcast over the action samples.
    z0 = z[:, :1]
    next_z, reward = world_model.rollout_step(z0, a, weights, world_model.project_latent(z0, weights))
    th.testing.assert_close(next_z, world_model.next(z0.expand_as(z), a), **TOL)
    th.testing.assert_close(reward, world_model.reward_value(z0.expand_as(z), a), **TOL)


def test_fast_value_estimate_equals_the_plain_one(world_model):
    z, actions = th.randn(3, 32).softmax(-1), th.rand(4, 3, 50, 3) * 2 - 1
    th.manual_seed(2)
    plain = estimate_value(world_model, z, actions, 0.97)
    weights = world_model.rollout_weights()
    th.manual_seed(2)
    fast = estimate_value_fast(world_model, z, actions, 0.97, weights, world_model.project_latent(z, weights))
    th.testing.assert_close(fast, plain, **TOL)


def test_two_selected_q_heads_equal_all_heads_then_indexed(world_model):
    z, a = th.randn(11, 32).softmax(-1), th.rand(11, 3) * 2 - 1
    all_heads = world_model.q_logits(z, a)
    th.manual_seed(4)
    q = world_model.q_value(z, a, "avg")
    th.manual_seed(4)
    heads = world_model.random_q_heads(2)
    by_hand = two_hot_inv(all_heads[heads], world_model.bins).mean(0)
    th.testing.assert_close(q, by_hand, **TOL)


def test_batched_planning_equals_planning_each_env_alone(world_model, monkeypatch):
    # With the random draws replaced by fixed ones per env, batching envs changes nothing.
    config = PlannerConfig(horizon=3, iterations=3, num_samples=40, num_elites=6, num_pi_trajs=0, discount=0.95)
    z = th.randn(2, 32).softmax(-1)
    noise = th.randn(3, 3, 2, 40, 3)  # (iteration, H, env, sample, A)
    calls = {"n": 0}

    def fixed_randn(*shape, **kwargs):
        out = noise[calls["n"]] if shape[1] == 2 else noise[calls["n"]][:, env]
        calls["n"] += 1
        return out.reshape(shape)

    monkeypatch.setattr(world_model, "random_q_heads", lambda n=2: th.tensor([0, 1]))
    monkeypatch.setattr(world_model, "policy", lambda z, eps=None: type("P", (), {"action": th.tanh(z[..., :3])})())
    monkeypatch.setattr(th, "randn", fixed_randn)
    env = None
    batched = plan(world_model, z, th.zeros(2, 3, 3), config)
    for env in range(2):
        calls["n"] = 0
        single = plan(world_model, z[env : env + 1], th.zeros(1, 3, 3), config)
        # Matmul rounding differs with the batch shape (~1e-6 in the values, see below) and the
        # exponential MPPI weights amplify it over the iterations.
        th.testing.assert_close(single.mean[0], batched.mean[env], atol=1e-4, rtol=0)
        th.testing.assert_close(single.std[0], batched.std[env], atol=1e-4, rtol=0)


def test_batched_value_estimate_equals_each_env_alone(world_model, monkeypatch):
    monkeypatch.setattr(world_model, "random_q_heads", lambda n=2: th.tensor([1, 3]))
    z, actions = th.randn(3, 32).softmax(-1), th.rand(3, 3, 30, 3) * 2 - 1
    weights = world_model.rollout_weights()
    th.manual_seed(6)
    batched = estimate_value_fast(world_model, z, actions, 0.9, weights, world_model.project_latent(z, weights))
    for env in range(3):
        z_env, a_env = z[env : env + 1], actions[:, env : env + 1]
        th.manual_seed(6)
        noise = th.randn(3, 30, 3)[env : env + 1]  # the policy noise the batched call drew for this env
        monkeypatch.setattr(th, "randn_like", lambda mu, noise=noise: noise.expand_as(mu))
        single = estimate_value_fast(
            world_model, z_env, a_env, 0.9, weights, world_model.project_latent(z_env, weights)
        )
        monkeypatch.undo()
        monkeypatch.setattr(world_model, "random_q_heads", lambda n=2: th.tensor([1, 3]))
        # Matmul rounding differs with the batch shape (~1e-7 relative per layer), and symexp of the
        # decoded rewards and values amplifies it: 1e-4 relative, where a wrong env would be off by O(1).
        th.testing.assert_close(single[0], batched[env], atol=1e-5, rtol=1e-4)


def test_compile_flag_falls_back_to_eager_when_compilation_fails(world_model, monkeypatch):
    from sb3_tdmpc_pc2 import compile as compile_module

    def broken_compile(fn, **kwargs):
        def run(*args, **kw):
            raise RuntimeError("no C++ compiler")

        return run

    monkeypatch.setattr(compile_module.th, "compile", broken_compile)
    value_fn = compile_module.maybe_compile(estimate_value_fast, True)
    z, actions = th.randn(2, 32).softmax(-1), th.rand(3, 2, 20, 3) * 2 - 1
    weights = world_model.rollout_weights()
    projected = world_model.project_latent(z, weights)
    th.manual_seed(5)
    assert not value_fn.fell_back
    with pytest.warns(UserWarning, match="running it eagerly"):
        fallback = value_fn(world_model, z, actions, 0.9, weights, projected)
    assert value_fn.fell_back
    th.manual_seed(5)
    th.testing.assert_close(fallback, estimate_value_fast(world_model, z, actions, 0.9, weights, projected))
    assert compile_module.maybe_compile(estimate_value_fast, False) is estimate_value_fast


def test_dropout_drops_at_rate_p_and_keeps_the_mean():
    from sb3_tdmpc_pc2.layers import dropout

    th.manual_seed(7)
    x = th.ones(400_000, requires_grad=True)
    y = dropout(x, 0.01)
    dropped = (y == 0).float().mean().item()
    assert abs(dropped - 0.01) < 5 * (0.01 * 0.99 / 400_000) ** 0.5  # within 5 binomial sigmas
    th.testing.assert_close(y[y != 0], th.full_like(y[y != 0], 1 / 0.99))
    y.sum().backward()
    th.testing.assert_close(x.grad, y.detach())  # the gradient passes through the same mask
    assert dropout(x, 0.01, training=False) is x


def test_dropout_covers_the_whole_tensor_up_to_its_last_entry():
    """The Geometric gaps are drawn in a fixed number; they must still reach the end of the tensor, so the
    last entries are dropped at rate p like the first (a shortfall would leave the tail undropped)."""
    from sb3_tdmpc_pc2.layers import _sparse_keep_multiplier

    th.manual_seed(10)
    n, p, calls = 20_000, 0.05, 200
    dropped = th.stack([_sparse_keep_multiplier(n, p, th.float32, th.device("cpu")) == 0 for _ in range(calls)])
    tail = dropped[:, -200:].float().mean().item()  # 40,000 entries at the very end
    head = dropped[:, :200].float().mean().item()
    sigma = (p * (1 - p) / (200 * calls)) ** 0.5
    assert abs(tail - p) < 5 * sigma and abs(head - p) < 5 * sigma
    assert dropped[:, -1].any()  # the last entry itself is reachable
    # Counts per call are Binomial(n, p): mean n p, variance n p (1 - p).
    counts = dropped.sum(1).float()
    assert abs(counts.mean().item() - n * p) < 5 * (n * p * (1 - p) / calls) ** 0.5
    assert 0.7 < counts.var().item() / (n * p * (1 - p)) < 1.3


@pytest.mark.parametrize("p", [0.01, 0.3])
def test_dropout_gaps_are_geometric_draws(p):
    """The gaps are ``Tensor.geometric_``'s own draws (the same values, and the generator left where it leaves
    it), made from uniforms so that a compiled graph needs no Python fallback for ``aten.geometric``."""
    from sb3_tdmpc_pc2.layers import _sparse_keep_multiplier

    n = 5000
    expected = n * p
    count = int(expected + layers._GAP_MARGIN_SIGMAS * math.sqrt(expected + 1.0)) + 64
    th.manual_seed(3)
    gaps = th.empty(count, dtype=th.float64).geometric_(p)
    after = th.rand(3)
    positions = gaps.cumsum(0).sub(1.0).clamp(max=float(n)).long()
    keep = th.full((n + 1,), 1.0 / (1.0 - p)).index_fill_(0, positions, 0.0)[:n]
    th.manual_seed(3)
    th.testing.assert_close(_sparse_keep_multiplier(n, p, th.float32, th.device("cpu")), keep, rtol=0, atol=0)
    th.testing.assert_close(th.rand(3), after, rtol=0, atol=0)
    from torch.fx.experimental.proxy_tensor import make_fx

    traced = make_fx(lambda: _sparse_keep_multiplier(n, p, th.float32, th.device("cpu")))()
    ops = {str(node.target) for node in traced.graph.nodes if node.op == "call_function"}
    assert not any("geometric" in op for op in ops), ops


def test_losses_trace_as_one_graph_each_with_dropout_on(world_model):
    """Dropout draws its gaps with static shapes, so torch.compile sees each loss as one graph: a break at
    every dropout call (as the earlier data-dependent version had) splits the update into ~20 graphs."""
    from sb3_tdmpc_pc2.losses import policy_loss, world_model_loss
    from sb3_tdmpc_pc2.math import RunningScale

    world_model.train()
    assert world_model.q_ensemble.dropout > 0
    obs, actions = th.randn(4, 8, 7), th.rand(3, 8, 3) * 2 - 1
    rewards, terminated = th.randn(3, 8, 1), th.zeros(3, 8, 1)
    th._dynamo.reset()
    explanation = th._dynamo.explain(world_model_loss)(world_model, obs, actions, rewards, terminated, 0.99)
    assert explanation.graph_break_count == 0, explanation.break_reasons
    latents = world_model_loss(world_model, obs, actions, rewards, terminated, 0.99).latents.detach()
    plan_mean, plan_std = th.rand(3, 8, 3) * 2 - 1, th.rand(3, 8, 3) + 0.05
    explanation = th._dynamo.explain(policy_loss)(world_model, latents, plan_mean, plan_std, RunningScale(tau=0.5))
    th._dynamo.reset()
    assert explanation.graph_break_count == 0, explanation.break_reasons


@pytest.mark.slow
def test_compiled_losses_equal_eager():
    """The losses compiled alone (the update where the optimisers are not plain Adams; the fused update and
    the compiled decision are checked in test_train_step.py). A C++ compiler is needed; skipped without one."""
    import shutil

    from sb3_tdmpc_pc2.compile import maybe_compile
    from sb3_tdmpc_pc2.losses import policy_loss, world_model_loss
    from sb3_tdmpc_pc2.math import RunningScale

    if shutil.which("g++") is None and shutil.which("c++") is None:
        pytest.skip("no C++ compiler for Inductor")
    th.manual_seed(0)
    model = WorldModel(5, 2, resolve_model_size(1, latent_dim=16, mlp_dim=32, enc_dim=32, num_q=3))
    with th.no_grad():
        for weight in model.q_ensemble.weights:
            weight.normal_(0, 0.3)
    model.train()  # dropout on: its draws must match too
    obs, actions = th.randn(4, 8, 5), th.rand(3, 8, 2) * 2 - 1
    rewards, terminated = th.randn(3, 8, 1), th.zeros(3, 8, 1)
    results = []
    compiled_loss = maybe_compile(world_model_loss, True)
    for fn in (world_model_loss, compiled_loss):
        model.zero_grad(set_to_none=True)
        th.manual_seed(2)
        loss = fn(model, obs, actions, rewards, terminated, 0.99)
        loss.total.backward()
        grads = [p.grad.clone() for p in model.parameters() if p.grad is not None]
        results.append((loss.total.detach(), grads, loss.latents.detach()))
    assert not compiled_loss.fell_back
    (eager_total, eager_grads, latents), (total, grads, _) = results
    th.testing.assert_close(total, eager_total, rtol=1e-5, atol=1e-6)
    assert len(grads) == len(eager_grads)
    for g, e in zip(grads, eager_grads, strict=True):
        th.testing.assert_close(g, e, rtol=1e-4, atol=1e-6)
    plan_mean, plan_std = th.rand(3, 8, 2) * 2 - 1, th.rand(3, 8, 2) + 0.05
    values = []
    compiled_policy_loss = maybe_compile(policy_loss, True)
    for fn in (policy_loss, compiled_policy_loss):
        scale = RunningScale(tau=0.5)
        scale.value.fill_(3.0)
        th.manual_seed(3)
        values.append((fn(model, latents, plan_mean, plan_std, scale).total.detach(), scale.value.clone()))
    assert not compiled_policy_loss.fell_back
    th.testing.assert_close(values[1][0], values[0][0], rtol=1e-5, atol=1e-6)
    th.testing.assert_close(values[1][1], values[0][1])


def test_sparse_dropout_masks_the_same_entries_forward_and_backward_in_any_layout():
    from sb3_tdmpc_pc2.layers import dropout

    th.manual_seed(8)
    base = th.randn(300, 2, 700)
    x = base.transpose(0, 1).requires_grad_()  # permuted, as the Q ensemble's first layer
    assert not x.is_contiguous()
    y = dropout(x, 0.05)
    dropped = y == 0
    assert abs(dropped.float().mean().item() - 0.05) < 5 * (0.05 * 0.95 / x.numel()) ** 0.5
    th.testing.assert_close(y[~dropped], x[~dropped] / 0.95)
    upstream = th.randn_like(y)
    (y * upstream).sum().backward()
    th.testing.assert_close(x.grad, th.where(dropped, 0.0, upstream / 0.95))
    # Entry by entry independent: the dropped share of each row is binomial, no row all kept or all dropped.
    rows = dropped.reshape(-1, 700).float().mean(1)
    assert rows.min() > 0.0 and rows.max() < 0.2


def test_soft_cross_entropy_equals_the_dense_two_hot_form_with_gradients():
    from sb3_tdmpc_pc2.math import soft_cross_entropy, two_hot

    th.manual_seed(9)
    logits = th.randn(3, 4, 6, 101, requires_grad=True)  # (heads, H, B, bins): targets broadcast over heads
    # some targets (±1e6) lie far past the edges of the bins
    targets = th.cat([th.randn(4, 5, 1) * 30, th.tensor([1e6, -1e6, 0.0, 5.0]).reshape(4, 1, 1)], dim=1)
    fast = soft_cross_entropy(logits, targets, 101, -10.0, 10.0)
    upstream = th.randn_like(fast)
    (grad_fast,) = th.autograd.grad(fast, logits, upstream)
    dense = -(two_hot(targets, 101, -10.0, 10.0) * F.log_softmax(logits, dim=-1)).sum(-1, keepdim=True)
    (grad_dense,) = th.autograd.grad(dense, logits, upstream)
    th.testing.assert_close(fast, dense, **TOL)
    th.testing.assert_close(grad_fast, grad_dense, **TOL)
