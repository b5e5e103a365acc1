"""Progress of ``compare``'s grid: a line per run when an attempt starts, at each evaluation and at its end.

Read from the run folders' files (``progress.json``, ``evaluations.csv``, ``run.json``), so it reports runs on
any backend, a Ray cluster's nodes included.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from sb3_tdmpc_pc2.experiments.run import PROGRESS_FILE


class ProgressReporter:
    """While the grid runs, print a line per run when an attempt starts, per evaluation (steps done of the total,
    the evaluation's return, an estimate of the time left) and when it finishes.

    It polls each run folder's ``progress.json``, ``evaluations.csv`` and ``run.json`` every ``interval`` seconds
    from a background thread (the folders are shared with the cluster's nodes), so it works with every backend.
    Use it as a context manager: leaving it polls a last time.

    :param run_dirs: the run folders (``.../runs/NAME/seed_S``)
    :param interval: seconds between polls
    :param write: where the lines go
    """

    def __init__(self, run_dirs: Sequence[str], interval: float = 1.0, write: Callable[[str], None] | None = None):
        self.run_dirs, self.interval = [Path(run_dir) for run_dir in run_dirs], interval
        self.write = write or (lambda line: print(line, flush=True))
        self.seen = {run_dir: self._earlier(run_dir) for run_dir in self.run_dirs}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="compare-progress", daemon=True)

    @staticmethod
    def _earlier(run_dir: Path) -> dict[str, Any]:
        """What a run folder already holds from earlier attempts (a run extended or resumed), not to report again."""
        seen: dict[str, Any] = {"attempt": 0, "step": -1, "done": False}
        try:
            seen["attempt"] = json.loads((run_dir / PROGRESS_FILE).read_text())["attempt"]
            seen["step"] = int((run_dir / "evaluations.csv").read_text().splitlines()[-1].split(",")[0])
        except (OSError, ValueError, KeyError, IndexError):  # a new run
            pass
        return seen

    def __enter__(self) -> ProgressReporter:
        self._thread.start()
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self._stop.set()
        self._thread.join()
        self.poll()

    def _loop(self) -> None:
        while not self._stop.wait(self.interval):
            self.poll()

    def poll(self) -> None:
        """Print what happened in every run since the last poll."""
        for run_dir in self.run_dirs:
            try:
                self._poll_run(run_dir)
            except (OSError, ValueError, KeyError, IndexError):  # a file being replaced, or not written yet
                continue

    def _poll_run(self, run_dir: Path) -> None:
        seen, label = self.seen[run_dir], f"{run_dir.parent.name} {run_dir.name}"
        if seen["done"] or not (run_dir / PROGRESS_FILE).exists():
            return
        progress = json.loads((run_dir / PROGRESS_FILE).read_text())
        if progress["attempt"] != seen["attempt"]:
            seen.update(attempt=progress["attempt"], step=progress["start_step"])
            where = f"resumes from step {progress['start_step']}" if progress["start_step"] else "starts"
            self.write(f"compare: {label}: attempt {progress['attempt']} {where} ({progress['timesteps']} steps)")
        total, done_steps = progress["timesteps"], progress["steps"] - progress["start_step"]
        rate = done_steps / max(progress["time"] - progress["started"], 1e-9) if done_steps > 0 else None
        rows = (
            (run_dir / "evaluations.csv").read_text().splitlines()[1:] if (run_dir / "evaluations.csv").exists() else []
        )
        for row in rows:
            step, mean_reward = int(row.split(",")[0]), float(row.split(",")[1])
            if step <= seen["step"]:
                continue
            seen["step"] = step
            left = f", about {_duration(max(total - step, 0) / rate)} left" if rate and step < total else ""
            self.write(
                f"compare: {label}: {step}/{total} steps ({100 * step // max(total, 1)} %), "
                f"eval return {mean_reward:.1f}{left}"
            )
        info = json.loads((run_dir / "run.json").read_text()) if (run_dir / "run.json").exists() else {}
        if info.get("done"):
            seen["done"] = True
            seconds = sum(attempt["seconds"] for attempt in info["attempts"])
            self.write(
                f"compare: {label}: done, {info['steps']} steps in {_duration(seconds)} "
                f"({len(info['attempts'])} attempt{'s' if len(info['attempts']) > 1 else ''})"
            )


def _duration(seconds: float) -> str:
    """``1h02m``, ``3m05s``."""
    minutes, seconds = divmod(int(round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h{minutes:02d}m" if hours else f"{minutes}m{seconds:02d}s"
