"""Side-by-side runs over seeds as Ray tasks, aggregated with rliable.

``python -m sb3_tdmpc_pc2.experiments.compare --env cartpole-swingup --algos tdmpcpc2 tdmpc2 sac ppo --seeds 3
--timesteps 100000``

Every (algo, seed) is a Ray task that runs one isolated process (its own seed, folder and
checkpoints, hyperparameters from the rl-zoo3 configs). A process that dies (or a Ray worker that
is lost) is retried and resumes from its last checkpoint: model, replay buffer and ``VecNormalize``
statistics, written atomically every ``--save-freq`` steps and at the end. A finished run is never
rerun, so calling the command again only re-aggregates; called with a larger ``--timesteps``, it
extends the finished runs from their last checkpoint (on their evaluation grid: without ``--eval-freq``,
a run keeps the one it was made with; a new run evaluates every ``timesteps / 10``). Other changed settings
(the env's config entry, ``--eval-freq``, ``--eval-episodes``) are refused, naming each key that differs:
each run stores its settings in ``spec.json``. ``--address auto`` (or ``HOST:PORT``) joins an existing Ray
cluster, whose nodes must share ``--out``.

An ``--algos`` entry NAME uses ``CONF_DIR/NAME.yml``. NAME is an algorithm (``tdmpcpc2``, ``sac``, ...)
or a variant whose config names its algorithm in a top-level ``algo:`` key; its runs are labelled and
stored as NAME. A variant either holds its own env entries, or derives them from another config of
the folder: ``base: tdmpcpc2.yml`` and ``hyperparams: {policy_objective: awac}`` (each entry of the
base with these keys set), as ``zoo_configs/awac.yml`` does.

While the grid runs, a line per run reports each attempt's start, each evaluation (steps done of the total,
its return, the time left) and the end.

Evaluations lie on the ``--eval-freq`` grid up to ``--timesteps``, plus one at the last step run.
Off-policy algorithms stop at ``--timesteps``; PPO finishes its last rollout (``n_envs * n_steps``
steps), and the steps it actually ran are reported.

Results, in ``--out`` (default ``compare/ENV``):

* ``runs/NAME/seed_S/``: ``evaluations.csv`` (``timesteps, mean_reward`` and, for the TD-MPC
  family, ``mean_reward_pi, q_estimate, mc_return, value_bias_pct``), ``spec.json`` (the run's
  settings), ``run.json`` (steps run, attempts: the step each started from, its wall-clock and node),
  ``progress.json`` (the current attempt's progress), ``stdout.log`` (the SB3 logger's ``rollout/``,
  ``train/`` and ``eval/`` metrics, every episode for off-policy algorithms), ``final_model.zip`` and
  ``checkpoint/`` (the latest checkpoint only; the replay buffer holds only its filled rows);
* ``learning_curves.png``: IQM and mean return with 95 % stratified-bootstrap CIs (rliable), with
  published curves from ``--reference DIR`` (``DIR/NAME/ENV.csv`` with columns ``step, reward, seed``);
* ``value_bias.png``: the nominal policy's value bias ``100 (Q - V) / |V|`` and ``Q`` against ``V``;
* ``results.md``: the table of final returns and value biases;
* ``evaluations.csv``: every run's evaluations in one table (``algo, seed, timesteps``, the metrics above,
  ``run_seconds``), the data behind the report, small enough to publish beside it. ``aggregate`` reads it
  where the ``runs/`` folders are not kept.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

from sb3_tdmpc_pc2.config_files import resolve_config_path
from sb3_tdmpc_pc2.evaluation import PROTOCOLS
from sb3_tdmpc_pc2.experiments.backends import INTERRUPTED, default_threads, run_grid
from sb3_tdmpc_pc2.experiments.configs import _entry, check_env, resolve_algos
from sb3_tdmpc_pc2.experiments.evaluations import check_reference, load_runs, positive_int, program_name
from sb3_tdmpc_pc2.experiments.report import report
from sb3_tdmpc_pc2.experiments.run import RunSpec, plan_run, prepare_run, run, run_pack, why_not_packed


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog=program_name("sb3_tdmpc_pc2.experiments.compare"),
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--env", required=True, help="environment ID, e.g. cartpole-swingup")
    parser.add_argument(
        "--algos",
        nargs="+",
        default=["tdmpcpc2", "tdmpc2", "sac", "ppo"],
        help="algorithms or variants: NAME reads CONF_DIR/NAME.yml, whose algo: key names a variant's algorithm",
    )
    parser.add_argument("--seeds", type=positive_int, default=3, help="number of seeds (0 .. N-1), at least 1")
    parser.add_argument("--timesteps", type=int, required=True, help="environment steps per run")
    parser.add_argument(
        "--eval-freq",
        type=int,
        default=None,
        help="steps between evaluations (default: the runs' own when extending or resuming, else timesteps / 10)",
    )
    parser.add_argument("--eval-episodes", type=int, default=5, help="episodes per evaluation (planner and pi)")
    parser.add_argument("--save-freq", type=int, default=None, help="steps between checkpoints (default: eval-freq)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: compare/ENV)")
    parser.add_argument("--conf-dir", type=Path, default=None, help="folder of NAME.yml (default: zoo_configs)")
    parser.add_argument(
        "--reference",
        type=Path,
        default=None,
        help="published curves: DIR/NAME/ENV.csv; results/reference (TD-MPC2's) is installed with the package",
    )
    parser.add_argument("--backend", choices=["ray", "local"], default="ray", help="Ray tasks or a local process pool")
    parser.add_argument(
        "--address", default=None, help="Ray cluster to join ('auto' or HOST:PORT); default: a local one"
    )
    parser.add_argument("--num-cpus", type=int, default=None, help="cores of a local Ray / pool (default: all)")
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch threads per run (default: cores / parallel runs, at least 1; 1 on a cluster)",
    )
    parser.add_argument("--max-retries", type=int, default=3, help="restarts of a run that dies")
    parser.add_argument("--bootstrap-reps", type=int, default=2000, help="stratified-bootstrap replicates")
    parser.add_argument(
        "--report-steps",
        type=int,
        nargs="*",
        default=[],
        help="also tabulate the results at these steps (e.g. 25000 50000 100000)",
    )
    parser.add_argument(
        "--eval-protocol",
        choices=sorted(PROTOCOLS),
        default="paper",
        help="the planner's evaluation: paper (fresh MPPI noise at each decision, as the published curves; default) "
        "or fixed (predict(deterministic=True)'s fixed noise, the runs made before this option)",
    )
    parser.add_argument(
        "--pack",
        type=positive_int,
        default=1,
        help="seeds per process: each algorithm's seeds run P at a time as one computation (packed seeds; "
        "TD-MPC family only, others run unpacked); 1: a process per run",
    )
    parser.add_argument("--device", default="auto")
    # Testing: "NAME:SEED:STEP" kills that run's process (SIGKILL) when it reaches STEP, on its first attempt.
    parser.add_argument("--fault-at", default=None, help=argparse.SUPPRESS)
    return parser.parse_args(argv)


def default_eval_freqs(run_dirs: Sequence[Path], timesteps: int) -> dict[Path, int]:
    """The ``--eval-freq`` of each run folder when none is given: the one its ``spec.json`` stores (a run being
    extended or resumed keeps its evaluation grid), else the one the grid's other runs store (all the same), else
    ``timesteps / 10``. So a larger ``--timesteps`` alone extends runs made with the default (it used to change
    the default, and the run was refused for another ``eval_freq``)."""
    stored = {}
    for run_dir in run_dirs:
        try:
            stored[run_dir] = int(json.loads((run_dir / "spec.json").read_text())["eval_freq"])
        except (OSError, ValueError, KeyError, TypeError):  # a new run
            continue
    values = set(stored.values())
    fallback = values.pop() if len(values) == 1 else max(timesteps // 10, 1)
    return {run_dir: stored.get(run_dir, fallback) for run_dir in run_dirs}


def pack_runs(specs: Sequence[RunSpec], to_run: Sequence[str], pack: int) -> list[str | list[str]]:
    """The grid's jobs: each run folder of ``to_run`` alone, or with ``pack`` > 1 each algorithm's runs ``pack`` at
    a time (a list of folders: one process, :func:`~sb3_tdmpc_pc2.experiments.run.run_pack`); runs that cannot be
    packed are said so and stay alone."""
    if pack == 1:
        return list(to_run)
    jobs: list[str | list[str]] = []
    by_name: dict[str, list[str]] = {}
    for spec in specs:
        if spec.run_dir not in to_run:
            continue
        reason = why_not_packed(spec)
        if reason is None:
            by_name.setdefault(spec.name, []).append(spec.run_dir)
            continue
        if spec.seed == 0:
            print(f"compare: --pack {pack}: the runs of {spec.name} run unpacked: {reason}", flush=True)
        jobs.append(spec.run_dir)
    for name, run_dirs in by_name.items():
        packs = [run_dirs[start : start + pack] for start in range(0, len(run_dirs), pack)]
        if len(packs[-1]) < pack:  # fewer runs than --pack asks for (--seeds 2 --pack 3, or a resume): say so
            sizes = " + ".join(str(len(runs)) for runs in packs)
            if len(run_dirs) == 1:
                shape = "it runs alone"
            elif len(packs) == 1:
                shape = f"one pack of {sizes}"
            else:
                shape = f"packs of {sizes}" + (" (the last run alone)" if len(packs[-1]) == 1 else "")
            runs = f"{len(run_dirs)} run{'' if len(run_dirs) == 1 else 's'}"
            print(f"compare: --pack {pack}: {name} has {runs} to run, so {shape}", flush=True)
        jobs.extend(packs)
    return [job[0] if isinstance(job, list) and len(job) == 1 else job for job in jobs]


def main(argv: Sequence[str] | None = None) -> str:
    """Run the grid (finished runs are skipped, extended or refused) and write the report; return the Markdown.

    :raises ValueError: for a bad ``--algos`` or ``--reference``, or an ``--out`` holding runs with other settings
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if threading.current_thread() is threading.main_thread():
        # Ctrl-C must stop the grid even when the parent ignored SIGINT (an ignored signal is inherited, and Python
        # then installs no KeyboardInterrupt handler): e.g. a process whose earlier run recorded an interrupt.
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if argv[:1] == ["--worker"]:
        try:
            specs = [RunSpec(**json.loads((Path(run_dir) / "spec.json").read_text())) for run_dir in argv[1:]]
            if len(specs) == 1:
                run(specs[0])
            else:
                run_pack(specs)
        except KeyboardInterrupt:  # recorded in run.json; the driver does not retry this exit code
            raise SystemExit(INTERRUPTED) from None
        return ""
    args = parse_args(argv)
    from sb3_tdmpc_pc2.zoo import CONFIG_DIR

    conf_dir = resolve_config_path(args.conf_dir, "--conf-dir", kind="folder") if args.conf_dir else CONFIG_DIR
    check_env(args.env)
    reference = None
    if args.reference is not None:  # results/reference: the checkout's, or the copy installed with the package
        reference = resolve_config_path(args.reference, "--reference", kind="folder")
        check_reference(reference, args.env)
    algos = resolve_algos(args.algos, conf_dir)
    out = args.out or Path("compare") / args.env
    run_dirs = {(name, seed): out / "runs" / name / f"seed_{seed}" for name in algos for seed in range(args.seeds)}
    eval_freqs = default_eval_freqs(list(run_dirs.values()), args.timesteps)
    n_runs = len(algos) * args.seeds
    threads = args.threads or default_threads(args.num_cpus, n_runs, cluster=args.address is not None)
    fault = {}
    if args.fault_at:
        name, seed, step = args.fault_at.split(":")
        fault[(name, int(seed))] = int(step)
    specs = [
        RunSpec(
            name,
            algo,
            args.env,
            seed,
            args.timesteps,
            str(run_dirs[name, seed].resolve()),
            str(config),
            _entry(config, args.env),
            args.eval_freq or eval_freqs[run_dirs[name, seed]],
            args.eval_episodes,
            args.save_freq or args.eval_freq or eval_freqs[run_dirs[name, seed]],
            args.device,
            threads,
            fault.get((name, seed)),
            args.eval_protocol,
        )
        for name, (algo, config) in algos.items()
        for seed in range(args.seeds)
    ]
    plans = [plan_run(spec) for spec in specs]  # every folder checked before any is written
    to_run = []
    for spec, plan in zip(specs, plans, strict=True):
        if plan == "run":
            prepare_run(spec)
            to_run.append(spec.run_dir)
    if to_run:
        run_grid(
            pack_runs(specs, to_run, args.pack), args.backend, args.address, args.num_cpus, args.max_retries, threads
        )
    text = report(
        out,
        args.env,
        load_runs(out, list(algos), range(args.seeds)),
        args.bootstrap_reps,
        reference,
        args.report_steps,
    )
    print(text)
    return text


def cli() -> None:
    """The console script (``tdmpcpc2-compare``): :func:`main`, a bad argument reported without a traceback, and
    Ctrl-C (which stops every run) with a line saying how to resume."""
    try:
        main()
    except ValueError as error:
        raise SystemExit(f"compare: error: {error}") from None
    except KeyboardInterrupt:
        print(
            "compare: interrupted: every run stopped, at its last checkpoint; the same command resumes them.",
            file=sys.stderr,
            flush=True,
        )
        raise SystemExit(INTERRUPTED) from None


if __name__ == "__main__":
    cli()
