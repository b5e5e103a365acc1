"""Evaluation protocols: what a deterministic decision of the planner draws its noise from.

``"paper"``: fresh MPPI noise at every decision and the chosen elite's first action, without action noise, as
the reference's ``eval_mode`` and TD-MPC2's published curves measure (the default of ``compare``,
:class:`~sb3_tdmpc_pc2.callbacks.ValueBiasCallback` and the experiment tools). ``"fixed"``:
``predict(deterministic=True)`` as SB3 users know it, repeatable, the noise drawn from a fixed seed for each
observation (:class:`~sb3_tdmpc_pc2.policy.TDMPCPolicy`). The two are not interchangeable: RESULTS.md measures
the difference.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

#: The protocols, by name, as ``evaluations.csv`` and ``spec.json`` record them.
PROTOCOLS: dict[str, str] = {
    "paper": "fresh MPPI noise at each decision, the chosen elite's first action (the reference's eval_mode)",
    "fixed": "predict(deterministic=True): MPPI noise from a fixed seed for each observation",
}


def check_protocol(name: str) -> str:
    """``name`` if it is a protocol of :data:`PROTOCOLS`, else a ``ValueError`` naming them."""
    if name not in PROTOCOLS:
        raise ValueError(f"Unknown evaluation protocol {name!r}; choose one of {sorted(PROTOCOLS)}.")
    return name


@contextlib.contextmanager
def protocol(model: Any, name: str) -> Iterator[None]:
    """Within the block, ``model.predict(..., deterministic=True)`` (and so SB3's ``evaluate_policy`` and
    ``EvalCallback``) plans under protocol ``name``; models without a planner are left as they are."""
    policy = getattr(model, "policy", model)
    check_protocol(name)
    if not hasattr(policy, "evaluation_protocol"):
        yield
        return
    before = policy.__dict__.get("evaluation_protocol")
    policy.evaluation_protocol = name
    try:
        yield
    finally:
        if before is None:
            del policy.evaluation_protocol
        else:
            policy.evaluation_protocol = before
