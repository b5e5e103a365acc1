"""Progress of ``compare``'s grid: a line per run when an attempt starts, at each evaluation and at its end, and
the lines of the long phases before the first evaluation (compiling, the pretraining burst) from each process's log.

Read from the run folders' files (``progress.json``, ``evaluations.csv``, ``run.json``, the logs), so it reports
runs on any backend, a Ray cluster's nodes included.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from sb3_tdmpc_pc2.experiments.run import PROGRESS_FILE

#: The lines of a run's process that the grid's output repeats, as ``learn`` prints them (at ``verbose=1``): the
#: first calls of a compiled model compile it for minutes (:mod:`sb3_tdmpc_pc2.compile`), and the pretraining burst
#: runs many minutes without an evaluation (:class:`sb3_tdmpc_pc2.progress.BurstProgress`).
RELAYED_PREFIXES = ("Compiling ", "Compiled ", "Pretraining burst:")


class LogRelay:
    """The new lines of one process's log (a run's ``stdout.log``, a pack's ``pack_seed_A-B.log``) that start with
    :data:`RELAYED_PREFIXES`, labelled ``compare: LABEL:``; each once: a pack's seeds print the same burst lines
    (up to their rates, after the first comma), one is enough.

    Lines already in the log when it is created (an earlier attempt's) are not repeated, nor a last line still
    being written.
    """

    def __init__(self, path: Path, label: str) -> None:
        self.path, self.label = path, label
        self.offset = path.stat().st_size if path.exists() else 0
        self.seen: set[str] = set()

    def poll(self) -> list[str]:
        """The lines to print since the last poll."""
        try:
            with self.path.open("rb") as log:
                log.seek(self.offset)
                data = log.read()
        except OSError:  # not created yet
            return []
        complete = data[: data.rfind(b"\n") + 1]
        self.offset += len(complete)
        lines = []
        for line in complete.decode(errors="replace").splitlines():
            said = line.split(",")[0]  # "Pretraining burst: 500/1000 updates", without the seed's own rate
            if line.startswith(RELAYED_PREFIXES) and said not in self.seen:
                self.seen.add(said)
                lines.append(f"compare: {self.label}: {line}")
        return lines


class ProgressReporter:
    """While the grid runs, print a line per run when an attempt starts, per evaluation (steps done of the total,
    the evaluation's return, an estimate of the time left) and when it finishes.

    It polls each run folder's ``progress.json``, ``evaluations.csv`` and ``run.json`` every ``interval`` seconds
    from a background thread (the folders are shared with the cluster's nodes), so it works with every backend.
    Use it as a context manager: leaving it polls a last time.

    :param run_dirs: the run folders (``.../runs/NAME/seed_S``)
    :param interval: seconds between polls
    :param write: where the lines go
    :param logs: ``{log file: label}`` of the processes whose compile and pretraining-burst lines are repeated
        (:class:`LogRelay`)
    """

    def __init__(
        self,
        run_dirs: Sequence[str],
        interval: float = 1.0,
        write: Callable[[str], None] | None = None,
        logs: Mapping[Path, str] | None = None,
    ):
        self.run_dirs, self.interval = [Path(run_dir) for run_dir in run_dirs], interval
        self.write = write or (lambda line: print(line, flush=True))
        self.relays = [LogRelay(Path(path), label) for path, label in (logs or {}).items()]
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
        """Print what happened in every run since the last poll (an attempt's start before its log's lines)."""
        for run_dir in self.run_dirs:
            try:
                self._poll_run(run_dir)
            except (OSError, ValueError, KeyError, IndexError):  # a file being replaced, or not written yet
                continue
        for relay in self.relays:
            for line in relay.poll():
                self.write(line)

    def _poll_run(self, run_dir: Path) -> None:
        seen, label = self.seen[run_dir], f"{run_dir.parent.name} {run_dir.name}"
        if seen["done"] or not (run_dir / PROGRESS_FILE).exists():
            return
        progress = json.loads((run_dir / PROGRESS_FILE).read_text())
        if progress["attempt"] != seen["attempt"]:
            seen.update(attempt=progress["attempt"], step=progress["start_step"])
            where = f"resumes from step {progress['start_step']}" if progress["start_step"] else "starts"
            self.write(f"compare: {label}: attempt {progress['attempt']} {where} ({progress['timesteps']} steps)")
        total, learning_starts = progress["timesteps"], progress.get("learning_starts", 0)
        # (steps, time) at the attempt's start and at each evaluation; a progress.json of an older version has
        # only the start and the latest
        history = progress.get("history")
        points = (
            [tuple(point) for point in history]
            if history
            else [
                (progress["start_step"], progress["started"]),
                (progress["steps"], progress["time"]),
            ]
        )
        rows = (
            (run_dir / "evaluations.csv").read_text().splitlines()[1:] if (run_dir / "evaluations.csv").exists() else []
        )
        for row in rows:
            step, mean_reward = int(row.split(",")[0]), float(row.split(",")[1])
            if step <= seen["step"]:
                continue
            seen["step"] = step
            seconds = seconds_left([p for p in points if p[0] <= step] if history else points, total, learning_starts)
            left = f", about {_duration(seconds)} left" if seconds is not None else ""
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


def seconds_left(points: Sequence[tuple[int, float]], total: int, learning_starts: int = 0) -> float | None:
    """The seconds an attempt needs to reach ``total`` steps, at the speed of its training steps so far.

    The first ``learning_starts`` steps of an off-policy run are random actions without updates, many times faster
    than the steps after them: timed together with those, they made a 40 s SAC run say "0m03s left". So there is
    no estimate while only such steps have run, and the speed is measured from the first point past them (or, with
    one point past them, from ``learning_starts`` at the time of the point before, which counts the last few
    random steps as training: a little long rather than short).

    :param points: ``(steps, wall-clock time)`` at the attempt's start and at each evaluation since, in order
    :param total: the steps the run is to reach
    :param learning_starts: the random steps before the first update (0: every step trains)
    :return: the seconds left, or ``None`` without an estimate (nothing trained yet, or done)
    """
    if len(points) < 2:
        return None
    last_step, last_time = points[-1]
    if last_step >= total or last_step <= learning_starts:
        return None
    training = [point for point in points if point[0] >= learning_starts]
    first_step, first_time = training[0] if len(training) >= 2 else (learning_starts, points[-2][1])
    if last_step <= first_step or last_time <= first_time:
        return None
    return (total - last_step) * (last_time - first_time) / (last_step - first_step)


def _duration(seconds: float) -> str:
    """``1h02m``, ``3m05s``."""
    minutes, seconds = divmod(int(round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h{minutes:02d}m" if hours else f"{minutes}m{seconds:02d}s"
