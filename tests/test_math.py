"""Numerical conventions, checked against values from the reference implementation."""

import math

import numpy as np
import pytest
import torch as th

from sb3_tdmpc_pc2.math import (
    RunningScale,
    bin_centers,
    episode_discount,
    gaussian_log_prob,
    simnorm,
    soft_cross_entropy,
    squashed_log_std,
    symexp,
    symlog,
    tanh_log_det_jacobian,
    two_hot,
    two_hot_inv,
)

BINS = (101, -10.0, 10.0)


def close(actual, expected, atol=1e-5):
    np.testing.assert_allclose(
        np.asarray(actual, dtype=np.float64), np.asarray(expected, dtype=np.float64), atol=atol, rtol=1e-5
    )


def test_symlog_symexp():
    x = th.tensor([-100.0, -1.0, 0.0, 0.5, 10.0])
    close(symlog(x), [-4.61512, -0.693147, 0.0, 0.405465, 2.397895])
    close(symexp(symlog(x)), [-99.999992, -1.0, 0.0, 0.5, 10.000001], atol=2e-5)


def test_two_hot_matches_reference():
    x = th.tensor([[0.3], [-2.5], [7.0], [1e6]])
    expected = [{51: 0.688179, 52: 0.311821}, {43: 0.263813, 44: 0.736187}, {60: 0.602795, 61: 0.397205}, {100: 1.0}]
    encoded = two_hot(x, *BINS)
    assert encoded.shape == (4, 101)
    for row, nonzero in zip(encoded, expected, strict=True):
        dense = np.zeros(101)
        for index, weight in nonzero.items():
            dense[index] = weight
        close(row, dense)
        assert row.sum().item() == pytest.approx(1.0, abs=1e-6)


def test_two_hot_round_trip():
    bins = bin_centers(*BINS)
    x = th.tensor([-250.0, -3.7, -0.01, 0.0, 0.42, 5.0, 1234.5])
    # log of the two-hot weights as logits decodes to the expected value of symlog(x) -> x itself.
    logits = th.log(two_hot(x, *BINS) + 1e-30)
    close(two_hot_inv(logits, bins).squeeze(-1), x, atol=1e-3)


def test_two_hot_inv_and_soft_ce_match_reference():
    bins = bin_centers(*BINS)
    logits = th.stack([th.linspace(-1, 1, 101), th.linspace(2, -2, 101), th.zeros(101)])
    close(two_hot_inv(logits, bins).squeeze(-1), [23.26762, -234.372589, 0.0], atol=1e-3)
    loss = soft_cross_entropy(logits, th.tensor([[0.3], [-2.5], [7.0]]), *BINS)
    close(loss.squeeze(-1), [4.753451, 4.970503, 4.61512])


def test_simnorm_groups_sum_to_one_and_match_reference():
    x = th.linspace(-2, 2, 16)
    y = simnorm(x, 8)
    close(y[:8], [0.04106, 0.053608, 0.06999, 0.09138, 0.119306, 0.155767, 0.20337, 0.26552])
    # x's second half is the first half + 2.1333 and softmax is shift-invariant: identical groups.
    close(y[8:], y[:8])
    z = simnorm(th.randn(5, 64) * 3, 8).reshape(5, 8, 8)
    close(z.sum(-1), np.ones((5, 8)))


def test_gaussian_log_prob_reference_and_textbook():
    eps = th.tensor([[0.5, -1.0, 2.0], [0.0, 0.1, -0.3]])
    log_std = th.tensor([[-1.0, 0.0, 0.5], [0.2, -0.4, 0.0]])
    close(gaussian_log_prob(eps, log_std).squeeze(-1), [-9.131816, -2.306816])
    # Textbook: sum(-eps^2/2 - log_std) - 3/2 log(2 pi), computed by hand for the first row.
    by_hand = (-0.125 + 1.0) + (-0.5) + (-2.0 - 0.5) - 1.5 * math.log(2 * math.pi)
    assert gaussian_log_prob(eps, log_std, "textbook")[0, 0].item() == pytest.approx(by_hand, abs=1e-5)
    with pytest.raises(ValueError, match="convention"):
        gaussian_log_prob(eps, log_std, "other")


def test_policy_sample_matches_reference():
    mu_raw, raw_log_std, eps = th.tensor([0.2, -0.5, 1.5]), th.tensor([0.0, -3.0, 4.0]), th.tensor([0.3, -0.7, 1.1])
    log_std = squashed_log_std(raw_log_std)
    close(log_std, [-4.0, -9.970328, 1.995975])
    action = th.tanh(mu_raw + eps * log_std.exp())
    close(action, [0.20265, -0.462143, 1.0])
    close(th.tanh(mu_raw), [0.197375, -0.462117, 0.905148])
    log_pi = gaussian_log_prob(eps, log_std) - tanh_log_det_jacobian(action)
    close(log_pi, [44.578945], atol=1e-4)


def test_running_scale_matches_reference():
    generator = th.Generator().manual_seed(1)
    batches = [th.randn(256, 1, generator=generator) * k for k in (1, 5, 20)]
    scale = RunningScale(tau=0.01)
    assert scale.value.item() == 1.0
    values = []
    for batch in batches:
        scale.update(batch)
        values.append(scale.value.item())
    close(values, [1.02384, 1.178873, 1.805557])
    close(scale(th.tensor([1.805557])), [1.0])


def test_running_scale_floor_is_one():
    scale = RunningScale(tau=1.0)
    scale.update(th.zeros(64, 1))
    assert scale.value.item() == 1.0


@pytest.mark.parametrize(("length", "gamma"), [(50, 0.95), (200, 0.975), (500, 0.99), (1000, 0.995), (10_000, 0.995)])
def test_discount_rule(length, gamma):
    assert episode_discount(length) == pytest.approx(gamma)
