"""dm_control's ``rewards.tolerance`` for the three sigmoids the H1-hand rewards use, without its overhead.

dm_control's version builds numpy arrays even for a scalar (tens of µs a call; a reward makes up to ten calls
per control step). :func:`tolerance` computes the same value with ``math``; it agrees with dm_control to
rounding (tested).
"""

from __future__ import annotations

import math
from typing import SupportsFloat

_SIGMOIDS = ("gaussian", "linear", "quadratic")


def _check(bounds: tuple[float, float], margin: float, sigmoid: str, value_at_margin: float) -> None:
    if bounds[0] > bounds[1]:
        raise ValueError(f"Lower bound must be <= upper bound, got {bounds}.")
    if margin < 0:
        raise ValueError(f"margin must be non-negative, got {margin}.")
    if sigmoid not in _SIGMOIDS:
        raise ValueError(f"Unknown sigmoid {sigmoid!r}; choose one of {_SIGMOIDS}.")
    if not (0 < value_at_margin < 1 if sigmoid == "gaussian" else 0 <= value_at_margin < 1):
        raise ValueError(f"value_at_margin {value_at_margin} is out of range for the {sigmoid!r} sigmoid.")


def _sigmoid_scale(sigmoid: str, value_at_margin: float) -> float:
    if sigmoid == "gaussian":
        return math.sqrt(-2 * math.log(value_at_margin))
    if sigmoid == "linear":
        return 1 - value_at_margin
    return math.sqrt(1 - value_at_margin)


def tolerance(
    x: SupportsFloat,
    bounds: tuple[float, float] = (0.0, 0.0),
    margin: float = 0.0,
    sigmoid: str = "gaussian",
    value_at_margin: float = 0.1,
) -> float:
    """1 when ``bounds[0] <= x <= bounds[1]``; outside, ``sigmoid`` of the distance to the nearest bound over
    ``margin`` (``value_at_margin`` at one margin), or 0 when ``margin`` is 0. ``x``: a float or a numpy scalar."""
    _check(bounds, margin, sigmoid, value_at_margin)
    value = float(x)
    lower, upper = bounds
    if lower <= value <= upper:
        return 1.0
    if margin == 0:
        return 0.0
    scaled = (lower - value if value < lower else value - upper) / margin * _sigmoid_scale(sigmoid, value_at_margin)
    if sigmoid == "gaussian":
        return math.exp(-0.5 * scaled**2)
    if abs(scaled) >= 1:
        return 0.0
    return 1 - scaled if sigmoid == "linear" else 1 - scaled**2
