"""The evaluation tables: each run's ``evaluations.csv``, the one table of every run that ``compare`` publishes
beside its report, and the published reference curves (``REFERENCE/NAME/ENV.csv``).

:func:`load_runs` (from the run folders) and :func:`read_evaluations` (from the published table) return the same
arrays, the input of ``compare``'s report and of ``aggregate``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_tdmpc_pc2.atomic import write_atomically
from sb3_tdmpc_pc2.evaluation import PROTOCOLS

#: The value-bias metrics of the TD-MPC family's evaluations, after ``timesteps, mean_reward``.
BIAS_COLUMNS = ("mean_reward_pi", "q_estimate", "mc_return", "value_bias_pct")
#: The last column: the evaluation protocol of the planner's return (:mod:`sb3_tdmpc_pc2.evaluation`; "deterministic"
#: for other algorithms). Tables made before it was recorded lack it; their planner returns used "fixed" noise.
PROTOCOL_COLUMN = "protocol"
PROTOCOL_BEFORE = "fixed"
#: The values of the protocol column: the planner's protocols, and "deterministic" (other algorithms' runs).
PROTOCOL_VALUES = (*PROTOCOLS, "deterministic")
#: The column of the published ``evaluations.csv`` that holds each run's wall-clock seconds (all attempts).
RUN_SECONDS = "run_seconds"
#: The columns a table's reader checks: integers, and numbers (empty where a run has no such metric).
INTEGER_COLUMNS = ("seed", "timesteps")
NUMBER_COLUMNS = ("mean_reward", *BIAS_COLUMNS, RUN_SECONDS)


class DamagedTableError(ValueError):
    """A table of evaluations that cannot be read as written (an empty file, a row cut off, a value that is not a
    number); the message names the file, the line and what is wrong with it."""


def read_table(path: Path, required: Sequence[str]) -> Any:
    """``path`` (an ``evaluations.csv``) as a pandas frame, once every line has been checked: the header holds the
    ``required`` columns, every row has the header's number of fields and a value in each ``required`` column,
    ``seed`` and ``timesteps`` are integers, the metrics numbers, ``protocol`` one of :data:`PROTOCOL_VALUES`.
    Blank lines are skipped, as pandas skips them.

    :raises DamagedTableError: for an empty file or the first line that fails a check, naming the file, the line
        and what is wrong with it
    """
    import csv

    import pandas as pd

    text = path.read_text()
    if not text.strip():
        raise DamagedTableError(
            f"{path} is empty (not even its header line, {','.join(required)},...): write it again, or remove it."
        )
    rows = list(csv.reader(text.splitlines()))
    header = rows[0]
    missing = [column for column in required if column not in header]
    if missing:
        raise DamagedTableError(
            f"{path} is not an evaluations.csv of compare or reference_loop: its header (line 1) has no "
            f"{', '.join(missing)} (it reads {','.join(header)!r}; such a table has {', '.join(required)})."
        )
    for number, row in enumerate(rows[1:], start=2):
        problem = _row_problem(header, row, required) if row else None
        if problem is not None:
            cut = number == len(rows) and not text.endswith("\n")
            raise DamagedTableError(
                f"{path}, line {number}: {problem}"
                + ("; it is the last line and has no line end: cut off while being written" if cut else "")
                + ". Repair that line or delete it, or write the table again."
            )
    return pd.read_csv(path)


def _row_problem(header: Sequence[str], row: Sequence[str], required: Sequence[str]) -> str | None:
    """What is wrong with one row of a table whose columns are ``header`` (``None``: nothing)."""
    if len(row) != len(header):
        return f"{len(row)} fields where the header names {len(header)} ({','.join(header)})"
    for column, value in zip(header, row, strict=True):
        if value == "":
            if column in required:
                return f"no value of {column}"
            continue
        if column in INTEGER_COLUMNS and not _is_integer(value):
            return f"{column} is {value!r}, not an integer"
        if column in NUMBER_COLUMNS and not _is_number(value):
            return f"{column} is {value!r}, not a number"
        if column == PROTOCOL_COLUMN and value not in PROTOCOL_VALUES:
            return f"{column} is {value!r}, none of {', '.join(PROTOCOL_VALUES)}"
    return None


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _is_integer(text: str) -> bool:
    return _is_number(text) and float(text).is_integer()


#: The columns every row of a run's own ``evaluations.csv`` (``runs/NAME/seed_S/``) has a value in.
RUN_COLUMNS = ("timesteps", "mean_reward")
#: The columns every row of the published ``evaluations.csv`` (:func:`write_evaluations`) has a value in.
PUBLISHED_COLUMNS = ("algo", "seed", "timesteps", "mean_reward", RUN_SECONDS)


def load_runs(out: Path, algos: Sequence[str], seeds: Sequence[int]) -> dict[str, dict[str, np.ndarray]]:
    """Per algo: ``timesteps`` (shared by its seeds) and one ``(seeds, steps)`` array per metric.

    :raises ValueError: for no seeds
    :raises DamagedTableError: for an ``evaluations.csv`` that cannot be read as written (:func:`read_table`)
    """
    _check_seeds(seeds)
    results = {}
    for algo in algos:
        frames = [read_table(out / "runs" / algo / f"seed_{seed}" / "evaluations.csv", RUN_COLUMNS) for seed in seeds]
        steps = sorted(set.intersection(*(set(frame["timesteps"]) for frame in frames)))
        frames = [frame.drop_duplicates("timesteps", keep="last").set_index("timesteps").loc[steps] for frame in frames]
        infos = [json.loads((out / "runs" / algo / f"seed_{seed}" / "run.json").read_text()) for seed in seeds]
        seconds = [sum(a["seconds"] for a in info["attempts"]) for info in infos]
        results[algo] = {
            "timesteps": np.array(steps),
            "seconds": np.array(seconds),
            "steps_run": np.array([info.get("steps", steps[-1]) for info in infos]),
            "steps_requested": np.array([info.get("timesteps_requested", steps[-1]) for info in infos]),
        }
        for column in frames[0].columns:  # mean_reward, and the value-bias columns of the TD-MPC family
            if column != PROTOCOL_COLUMN:
                results[algo][column] = np.stack([frame[column].to_numpy(dtype=float) for frame in frames])
        results[algo][PROTOCOL_COLUMN] = np.array([_protocol(frame) for frame in frames])
    return results


def positive_int(text: str) -> int:
    """An argparse type: an integer of at least 1 (``--seeds 0`` would leave nothing to run or report)."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {text}")
    return value


def program_name(module: str) -> str:
    """A tool's name in its help and errors: the console script that was run (``tdmpcpc2-compare``), or
    ``python -m MODULE`` when it runs as a module (where argparse would say ``compare.py``)."""
    invoked = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else ""
    return invoked if invoked and not invoked.endswith(".py") and invoked != "-c" else f"python -m {module}"


def _check_seeds(seeds: Sequence[int]) -> None:
    if len(seeds) == 0:
        raise ValueError("no seeds to load: pass at least one seed (--seeds 1 or more).")


def write_evaluations(path: Path, results: dict[str, dict[str, np.ndarray]]) -> None:
    """Every run's evaluations in one long table, a row per algo, seed and evaluation (``results`` as
    :func:`load_runs` loads seeds ``0 .. N-1``): see :func:`read_evaluations`."""
    import pandas as pd

    frames = []
    for algo, data in results.items():
        metrics = [key for key in ("mean_reward", *BIAS_COLUMNS) if key in data]
        for seed in range(data["mean_reward"].shape[0]):
            frame = pd.DataFrame({key: data[key][seed] for key in metrics})
            frame.insert(0, "timesteps", data["timesteps"])
            frame.insert(0, "seed", seed)
            frame.insert(0, "algo", algo)
            frame[RUN_SECONDS] = float(data["seconds"][seed])
            if PROTOCOL_COLUMN in data:
                frame[PROTOCOL_COLUMN] = str(data[PROTOCOL_COLUMN][seed])
            frames.append(frame)
    text = pd.concat(frames).to_csv(index=False, float_format="%.8g")
    write_atomically(path, lambda file: file.write(text.encode()))


def read_evaluations(
    path: Path, algos: Sequence[str], seeds: Sequence[int], protocol: str | None = None
) -> dict[str, dict[str, np.ndarray]]:
    """:func:`load_runs`'s arrays from a published ``evaluations.csv`` (:func:`write_evaluations`).

    A table may hold an algorithm's runs under both evaluation protocols (``results/cartpole-swingup/``):
    ``protocol`` then selects the runs to read.

    :param protocol: read only the rows of this protocol (rows of a table without the column are ``"fixed"``)
    :raises ValueError: when an algorithm or seed is not in the table, when an algorithm's rows are of more than
        one protocol and ``protocol`` is not given, or for no seeds
    :raises DamagedTableError: for a table that cannot be read as written (:func:`read_table`)
    """
    _check_seeds(seeds)
    table = read_table(path, PUBLISHED_COLUMNS)
    if PROTOCOL_COLUMN not in table:
        table[PROTOCOL_COLUMN] = PROTOCOL_BEFORE
    table[PROTOCOL_COLUMN] = table[PROTOCOL_COLUMN].fillna(PROTOCOL_BEFORE).astype(str)
    if protocol is not None:
        table = table[table[PROTOCOL_COLUMN] == protocol]
    results = {}
    for algo in algos:
        protocols = sorted(set(table[table["algo"] == algo][PROTOCOL_COLUMN]))
        if len(protocols) > 1:
            raise ValueError(
                f"{path} holds {algo}'s evaluations under more than one protocol ({', '.join(protocols)}): "
                "choose one (--protocol)."
            )
        runs = [table[(table["algo"] == algo) & (table["seed"] == seed)] for seed in seeds]
        absent = [seed for seed, run in zip(seeds, runs, strict=True) if run.empty]
        if absent:
            under = f" under protocol {protocol}" if protocol is not None else ""
            raise ValueError(
                f"{path} has no evaluations of {algo} seed(s) {absent}{under}; it holds {sorted(set(table['algo']))}."
            )
        steps = sorted(set.intersection(*(set(run["timesteps"]) for run in runs)))
        runs = [run.drop_duplicates("timesteps", keep="last").set_index("timesteps").loc[steps] for run in runs]
        metrics = [key for key in ("mean_reward", *BIAS_COLUMNS) if key in table and runs[0][key].notna().all()]
        results[algo] = {
            "timesteps": np.array(steps),
            "seconds": np.array([float(run[RUN_SECONDS].iloc[0]) for run in runs]),
            "steps_run": np.array([steps[-1]] * len(runs)),
            "steps_requested": np.array([steps[-1]] * len(runs)),
        }
        for key in metrics:
            results[algo][key] = np.stack([run[key].to_numpy(dtype=float) for run in runs])
        results[algo][PROTOCOL_COLUMN] = np.array([_protocol(run) for run in runs])
    return results


def _protocol(frame: Any) -> str:
    """The evaluation protocol of one run's rows (all the same), :data:`PROTOCOL_BEFORE` for a table without it."""
    if PROTOCOL_COLUMN not in frame:
        return PROTOCOL_BEFORE
    names = sorted(set(frame[PROTOCOL_COLUMN].dropna().astype(str)))
    return "+".join(names) if names else PROTOCOL_BEFORE


def load_reference(reference: Path, env: str) -> dict[str, Any]:
    """Published curves ``reference/NAME/ENV.csv`` (columns ``step, reward, seed``) as pandas frames."""
    import pandas as pd

    return {path.parent.name: pd.read_csv(path) for path in sorted(reference.glob(f"*/{env}.csv"))}


def check_reference(reference: Path, env: str) -> None:
    """Refuse a ``--reference`` folder that is missing or has no ``NAME/ENV.csv`` for ``env``."""
    if not reference.is_dir():
        raise ValueError(
            f"--reference {reference}: no such folder. It must hold NAME/{env}.csv files "
            "(columns step, reward, seed), e.g. results/reference/tdmpc2/cartpole-swingup.csv."
        )
    if not list(reference.glob(f"*/{env}.csv")):
        found = sorted(str(path.relative_to(reference)) for path in reference.glob("*/*.csv"))[:10]
        raise ValueError(
            f"--reference {reference} has no NAME/{env}.csv (found: {', '.join(found) or 'no CSV'}). "
            "Leave --reference out for this env, or add the published curve."
        )
