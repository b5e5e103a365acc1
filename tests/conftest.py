import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture
def tiny_kwargs():
    """A TDMPCPC2 small enough for CPU tests: tiny networks, few samples, short seed phase."""
    return dict(
        learning_starts=100,
        pretrain_steps=10,
        batch_size=16,
        buffer_size=2000,
        num_samples=16,
        num_elites=4,
        num_pi_trajs=2,
        iterations=2,
        policy_kwargs=dict(latent_dim=16, mlp_dim=32, enc_dim=32, num_q=2),
    )


def pytest_configure(config):
    # Tiny test models run fastest single-threaded, and 2-core CI machines oversubscribe otherwise.
    import torch

    torch.set_num_threads(1)
