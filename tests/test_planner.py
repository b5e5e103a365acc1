"""MPPI planner on a toy quadratic world model, warm starts and the policy's predict()."""

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_tdmpc_pc2.planner import PlannerConfig, plan
from sb3_tdmpc_pc2.policy import TDMPCPolicy
from sb3_tdmpc_pc2.world_model import PolicyOutput

TARGET = th.tensor([0.6, -0.3])


class QuadraticWorld:
    """Duck-typed world model: z is constant, R(z, a) = -|a - TARGET|^2, Q = 0, pi proposes zeros."""

    action_dim = 2

    def reward_value(self, z, a):
        return -((a - TARGET) ** 2).sum(-1, keepdim=True)

    def next(self, z, a):
        return z

    def policy(self, z):
        zeros = th.zeros(*z.shape[:-1], 2)
        return PolicyOutput(zeros, zeros, zeros[..., :1], zeros)

    def q_value(self, z, a, reduce="avg"):
        return th.zeros(*z.shape[:-1], 1)

    # The planner's fused rollout interface (see WorldModel.rollout_step).
    def rollout_weights(self):
        return None

    def project_latent(self, z, weights):
        return z

    def rollout_step(self, z, a, weights, projected=None):
        return z, self.reward_value(z, a)


def config(**kwargs):
    defaults = dict(
        horizon=3, iterations=8, num_samples=256, num_elites=32, num_pi_trajs=4, temperature=0.5, discount=0.9
    )
    return PlannerConfig(**{**defaults, **kwargs})


def test_mppi_mean_converges_to_the_optimum():
    th.manual_seed(0)
    z = th.zeros(3, 4)  # three envs planned in one batch
    result = plan(QuadraticWorld(), z, th.zeros(3, 3, 2), config(temperature=5.0))
    assert result.mean.shape == (3, 3, 2) and result.action.shape == (3, 2) and result.std.shape == (3, 2)
    th.testing.assert_close(result.mean, TARGET.expand(3, 3, 2), atol=0.05, rtol=0)
    th.testing.assert_close(result.action, TARGET.expand(3, 2), atol=0.15, rtol=0)
    assert th.all(result.std < 0.3) and th.all(result.std >= 0.05)


def test_more_iterations_get_closer():
    errors = []
    for iterations in (1, 6):
        th.manual_seed(1)
        result = plan(QuadraticWorld(), th.zeros(16, 4), th.zeros(16, 3, 2), config(iterations=iterations))
        errors.append((result.mean - TARGET).abs().mean().item())
    assert errors[1] < errors[0] / 2


def test_warm_start_is_shifted_one_step():
    # With a (near-)zero std every sample equals the initial mean, so the final mean shows the init.
    frozen = config(num_pi_trajs=0, min_std=1e-6, max_std=1e-6, iterations=1)
    warm = th.tensor([[[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]]])
    result = plan(QuadraticWorld(), th.zeros(1, 4), warm, frozen)
    expected = th.tensor([[[0.3, 0.4], [0.5, 0.6], [0.0, 0.0]]])
    th.testing.assert_close(result.mean, expected, atol=1e-5, rtol=0)
    th.testing.assert_close(result.action, expected[:, 0], atol=1e-5, rtol=0)


def test_config_validation():
    with pytest.raises(ValueError, match="num_elites"):
        PlannerConfig(num_samples=16, num_elites=32, num_pi_trajs=2)
    with pytest.raises(ValueError, match="horizon"):
        PlannerConfig(horizon=0)
    with pytest.raises(ValueError, match="num_pi_trajs"):
        PlannerConfig(num_samples=8, num_elites=4, num_pi_trajs=8)


def make_policy(**planner_kwargs):
    th.manual_seed(0)
    obs_space = spaces.Box(-np.inf, np.inf, (3,), np.float32)
    action_space = spaces.Box(-2.0, 2.0, (2,), np.float32)
    planner = config(**{"num_samples": 32, "num_elites": 4, "num_pi_trajs": 2, "iterations": 2, **planner_kwargs})
    return TDMPCPolicy(
        obs_space, action_space, lambda _: 1e-3, latent_dim=16, mlp_dim=32, enc_dim=32, num_q=2, planner=planner
    )


def test_predict_threads_the_warm_start_and_episode_start_resets_it():
    policy = make_policy(num_pi_trajs=0, min_std=1e-6, max_std=1e-6)
    obs = np.random.randn(2, 3).astype(np.float32)
    state = np.array([[[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]], [[-0.1, -0.2], [-0.3, -0.4], [-0.5, -0.6]]], np.float32)
    actions, new_state = policy.predict(obs, state, episode_start=np.array([False, True]), deterministic=True)
    assert new_state.shape == (2, 3, 2)
    np.testing.assert_allclose(new_state[0], [[0.3, 0.4], [0.5, 0.6], [0.0, 0.0]], atol=1e-5)
    np.testing.assert_allclose(new_state[1], np.zeros((3, 2)), atol=1e-5)
    np.testing.assert_allclose(actions, [[0.6, 0.8], [0.0, 0.0]], atol=1e-4)  # unscaled to [-2, 2]
    # A batch of another size resets the warm start instead of failing.
    _, reset_state = policy.predict(obs[:1], state, deterministic=True)
    np.testing.assert_allclose(reset_state, np.zeros((1, 3, 2)), atol=1e-5)


def test_predict_single_observation_and_bounds():
    policy = make_policy()
    action, state = policy.predict(np.zeros(3, np.float32))
    assert action.shape == (2,) and state.shape == (1, 3, 2)
    assert np.all(np.abs(action) <= 2.0)


def test_deterministic_returns_the_plan_mean_stochastic_adds_planner_noise():
    policy = make_policy()
    obs = th.randn(1, 3)
    det = policy.act(obs, deterministic=True)
    th.testing.assert_close(det.action, det.mean)
    # A deterministic plan draws from a generator seeded with DETERMINISTIC_PLAN_SEED (for each row): a stochastic
    # call with the global generator so seeded computes the same plan, then adds the planner noise.
    th.manual_seed(policy.DETERMINISTIC_PLAN_SEED)
    with th.no_grad():
        plan(policy.world_model, policy.world_model.encode(obs), th.zeros(1, policy.horizon, 2), policy.planner)
    eps = th.randn_like(det.action)  # the draw a stochastic decision makes after planning
    th.manual_seed(policy.DETERMINISTIC_PLAN_SEED)
    sto = policy.act(obs, deterministic=False)
    th.testing.assert_close(sto.mean, det.mean)
    th.testing.assert_close(sto.action, (det.mean + det.std * eps).clamp(-1, 1))
    many = policy.act(th.randn(512, 3), deterministic=False)
    assert (many.action - many.mean).abs().mean() > 0.01


def test_deterministic_planning_is_repeatable_and_leaves_the_global_rng_alone():
    policy = make_policy()
    obs, warm = th.randn(4, 3), th.rand(4, policy.horizon, 2) * 2 - 1
    th.manual_seed(11)
    before = th.get_rng_state()
    first = policy.act(obs, warm, deterministic=True)
    again = policy.act(obs, warm, deterministic=True)
    assert th.equal(th.get_rng_state(), before)  # training's random stream is not consumed
    th.testing.assert_close(again.action, first.action, rtol=0, atol=0)
    th.testing.assert_close(again.warm_start, first.warm_start, rtol=0, atol=0)
    other_state = policy.act(obs, th.zeros_like(warm), deterministic=True)
    assert not th.equal(other_state.action, first.action)  # the warm start is part of the input
    # SB3's predict, twice on the same observation and state: the same action.
    actions = [policy.predict(obs.numpy(), state=warm.numpy(), deterministic=True)[0] for _ in range(2)]
    np.testing.assert_array_equal(actions[0], actions[1])
    stochastic = [policy.act(obs, warm, deterministic=False).action for _ in range(2)]
    assert not th.equal(stochastic[0], stochastic[1])


def test_use_planner_false_acts_with_the_nominal_policy():
    policy = make_policy()
    policy.use_planner = False
    obs = th.randn(4, 3)
    decision = policy.act(obs, deterministic=True)
    expected = policy.world_model.policy(policy.world_model.encode(obs)).mean_action
    th.testing.assert_close(decision.action, expected)


@pytest.mark.parametrize("num_pi_trajs", [0, 4])
def test_plan_traces_as_one_graph_without_breaks(num_pi_trajs):
    """torch.compile sees the whole MPPI step as one graph: a break (e.g. an `out=` into a slice of the
    sample tensor) would leave the iteration loop to Python, with the value estimate compiled apart."""
    policy = make_policy(num_pi_trajs=num_pi_trajs)
    policy.set_training_mode(False)
    z = policy.world_model.encode(th.randn(2, 3))
    warm = th.zeros(2, policy.planner.horizon, 2)
    th._dynamo.reset()
    explanation = th._dynamo.explain(plan)(policy.world_model, z, warm, policy.planner)
    th._dynamo.reset()
    assert explanation.graph_break_count == 0, explanation.break_reasons
    assert explanation.graph_count == 1
