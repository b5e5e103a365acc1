"""Feedback during the pretraining burst, which can run for many minutes without a collected step."""

from __future__ import annotations

import time
import warnings
from collections.abc import Mapping
from typing import Any

import torch as th
from stable_baselines3.common.logger import Logger

from sb3_tdmpc_pc2.compile import compile_seconds


def _duration(seconds: float) -> str:
    minutes, seconds = divmod(int(round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h{minutes:02d}m" if hours else f"{minutes}m{seconds:02d}s"


class BurstProgress:
    """Progress of the burst of ``total`` updates that follows the seed phase.

    With ``progress_bar`` it shows its own bar (the training bar counts env steps, which stand still
    meanwhile). Every ``report_every`` updates (default: 5 % of the burst), but at most once per
    ``min_interval`` seconds, and at the end, it records the ``train/*`` means so far and dumps the
    logger, so ``train/*`` reaches every configured output during the burst; at ``verbose >= 1`` it
    also prints a line with updates/s and an estimate of the time left. Both leave out the time the updates spent
    compiling (:func:`~sb3_tdmpc_pc2.compile.compile_seconds`: the first update of a compiled model compiles it),
    which no later update repeats.

    :param total: updates in the burst
    :param logger: the algorithm's logger
    :param step: the env step the dumps are logged at
    :param n_updates: updates done before the burst (for ``train/n_updates``)
    :param verbose: 0 no line, 1 a line per report
    :param progress_bar: show a bar
    :param report_every: updates between reports (``None``: 5 % of ``total``)
    """

    #: Seconds between two reports at least (a short burst reports only at its end).
    min_interval = 10.0

    def __init__(
        self,
        total: int,
        logger: Logger,
        step: int,
        n_updates: int = 0,
        verbose: int = 0,
        progress_bar: bool = False,
        report_every: int | None = None,
    ) -> None:
        self.total, self.logger, self.step, self.n_updates, self.verbose = total, logger, step, n_updates, verbose
        self.report_every = report_every or max(1, round(total / 20))
        self.started = self.reported = time.perf_counter()
        self.compiled_before = compile_seconds()
        self.bar: Any = None
        if progress_bar:
            from tqdm.rich import tqdm

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # tqdm.rich is "experimental", as for SB3's own bar
                self.bar = tqdm(total=total, desc="pretraining burst (updates)", leave=False)
        if verbose >= 1:
            print(f"Pretraining burst: {total} updates on the seed data before collection continues.")

    def update(self, done: int, sums: Mapping[str, th.Tensor], count: int) -> None:
        """Called after each update; ``done`` updates of the burst so far, ``sums`` the ``train/*`` values
        summed over the ``count`` updates since the last dump."""
        if self.bar is not None:
            self.bar.update(1)
        now = time.perf_counter()
        if done != self.total and (done % self.report_every or now - self.reported < self.min_interval):
            return
        self.reported, elapsed = now, now - self.started
        compiling = compile_seconds() - self.compiled_before
        rate = done / max(elapsed - compiling, 1e-9)
        for key, total in sums.items():
            self.logger.record(f"train/{key}", (total / count).item())
        self.logger.record("train/n_updates", self.n_updates + done, exclude="tensorboard")
        self.logger.record("train/burst_updates", done)
        self.logger.record("train/burst_updates_per_s", rate)
        self.logger.dump(step=self.step)
        if self.verbose >= 1:
            left = (self.total - done) / rate
            when = f"done in {_duration(elapsed)}" if done == self.total else f"about {_duration(left)} left"
            if compiling > 0:
                when += f" ({_duration(compiling)} of it compiling, left out of the rate)"
            print(f"Pretraining burst: {done}/{self.total} updates, {rate:.1f} updates/s, {when}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
