"""docs/parameter_counts.md is what ``python -m tools.parameter_counts`` prints: the counts the docs quote cannot
drift from the code."""

from pathlib import Path

from tools import parameter_counts

ROOT = Path(__file__).resolve().parents[1]


def test_the_docs_page_is_the_tools_output():
    page = (ROOT / "docs" / "parameter_counts.md").read_text()
    assert page == parameter_counts.HEADER + parameter_counts.table()


def test_counts_leave_the_frozen_target_out():
    from sb3_tdmpc_pc2 import TDMPCPC2

    model = TDMPCPC2("cartpole-swingup", policy_kwargs=dict(latent_dim=32, mlp_dim=64, enc_dim=64, num_q=2))
    world_model = model.policy.world_model
    target = sum(p.numel() for p in world_model.target_q_ensemble.parameters())
    everything = sum(p.numel() for p in world_model.parameters())
    assert parameter_counts.trainable_parameters("cartpole-swingup", {}) == everything - target == 57_521
