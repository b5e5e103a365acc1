"""DeepMind Control tasks as Gymnasium IDs under the TD-MPC2 protocol (placeholder, see issue 3)."""

from __future__ import annotations


def register() -> None:
    """Register the DMControl IDs (idempotent)."""


def env_ids() -> list[str]:
    """The DMControl IDs this module registers."""
    return []
