"""rliable's interval estimates: IQM and mean over runs with 95 % stratified-bootstrap confidence intervals."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

#: ``{"iqm": (point, ci), "mean": (point, ci)}``, as :func:`interval_estimates` returns them
Estimates = dict[str, tuple[np.ndarray, np.ndarray]]


def bootstrap(
    score_dict: dict[str, Any], aggregate: Callable[..., Any], reps: int, seed: int = 0
) -> tuple[dict[str, Any], dict[str, Any]]:
    """rliable's ``get_interval_estimates`` (95 % stratified-bootstrap CIs), reproducible: the same ``seed``
    gives the same CI bounds.

    rliable's bootstraps draw their resampling indices from numpy's global generator (``np.random.choice`` in
    ``update_indices``), not from the ``random_state`` they are given, so the bounds varied between calls. The
    global generator is seeded with ``seed`` for the call and given back its former state afterwards (the
    caller's random stream is left as it was); ``seed`` is passed as ``random_state`` too.
    """
    from rliable import library

    state = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():  # arch deprecates rliable's `random_state` keyword
            warnings.simplefilter("ignore", FutureWarning)
            return library.get_interval_estimates(
                score_dict, aggregate, reps=reps, random_state=np.random.RandomState(seed)
            )
    finally:
        np.random.set_state(state)


def interval_estimates(scores: np.ndarray, reps: int, seed: int = 0) -> Estimates:
    """IQM and mean over runs of ``scores`` ``(runs, steps)`` per step, with 95 % stratified-bootstrap CIs.

    :return: ``{"iqm": (point (steps,), ci (2, steps)), "mean": ...}``
    """
    from rliable import metrics

    n_steps = scores.shape[1]

    def aggregate(x: np.ndarray) -> np.ndarray:  # x: (runs, tasks=1, steps)
        iqm = [metrics.aggregate_iqm(x[..., i]) for i in range(n_steps)]
        return np.array(iqm + [metrics.aggregate_mean(x[..., i]) for i in range(n_steps)])

    points, cis = bootstrap({"run": scores[:, None, :]}, aggregate, reps, seed)
    point, ci = points["run"], cis["run"]
    return {"iqm": (point[:n_steps], ci[:, :n_steps]), "mean": (point[n_steps:], ci[:, n_steps:])}


def iqm(values: np.ndarray) -> float:
    """rliable's interquartile mean of ``values``."""
    from rliable import metrics

    return float(metrics.aggregate_iqm(np.asarray(values, dtype=float)))


def iqm_note(seeds: int) -> str:
    """What the IQM over ``seeds`` returns is: rliable's IQM trims ``seeds // 4`` returns at each end, so up to 3
    seeds it is their mean."""
    if seeds == 1:
        return "with 1 seed the IQM is its return"
    kept = seeds - 2 * (seeds // 4)
    if kept == seeds:
        return f"with {seeds} seeds the IQM is the mean"
    return f"with {seeds} seeds the IQM is the mean of the middle {kept} returns"
