"""H1-hand humanoid locomotion suite re-created from HumanoidBench's figures (placeholder, see issue 4)."""

from __future__ import annotations


def register() -> None:
    """Register the h1hand IDs (idempotent)."""


def env_ids() -> list[str]:
    """The h1hand IDs this module registers."""
    return []
