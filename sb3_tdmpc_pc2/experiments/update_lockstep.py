"""The reference agent's updates and ours on the same replay data, side by side over thousands of updates.

``python -m sb3_tdmpc_pc2.experiments.update_lockstep --reference-path DIR --buffer RUN/checkpoint/replay_buffer_N.pkl
--actor-mode residual --updates 3000 --band --out lockstep.csv`` loads a replay buffer that one of ``compare``'s runs
saved (real transitions with the planner's stored mean and std), builds the reference's agent (a checkout of
``DarthUtopian/tdmpc_square_public`` given by path) and our model at the same small configuration, and updates both
on the same windows: one batch per update, drawn once and given to both.

By default (``--init shared --noise shared``) they also start from the same weights (ours, copied into the
reference) and draw the same noise: π's Gaussian noise and the Q ensemble's dropout masks come from one
:class:`~sb3_tdmpc_pc2.experiments.shared_noise.SharedNoise` stream, keyed by the draw's size and its order within
the update, so that the k-th draw of a given size is the same tensor in both codes. The two codes then differ only
in how they compute, and the rows show how long float rounding takes to grow into a visible difference. ``--band``
adds a third agent: our code again, from the same weights and noise, on a second batch stream, so that "within
noise" is a measured band (how far the same code moves when only the data differ).

The reference's Q dropout is always on: its ``Ensemble`` runs a copy of the first head made at construction, whose
training flag no later ``train()``/``eval()`` reaches, so every Q evaluation (TD targets, target heads, planning)
drops entries. Ours drops only in the online heads during training by default. ``--q-dropout train`` (default) runs
the reference with ours; ``--q-dropout always`` runs ours with the reference's, our policy's own
``q_dropout="always"`` option. ``--noise own`` leaves both codes'
own draws (and the reference's dropout) as they are.

Every ``--every`` updates it writes a row: for each agent the running Q scale ``S_q``, the mean and spread of
Q(h(s), π(h(s))) over a fixed set of 256 probe states, the mean log-likelihood of π's sample there and π's mean
standard deviation (the probes use fixed noise and no dropout), and the largest parameter difference between the
reference and ours (and between ours on the two streams). ``--summarize FILE.csv ...`` reads such files back and
prints, per quantity, the band's level, the largest gap and where the gap first exceeds a tenth of the band.

Equal single updates on identical inputs are tested against recorded values (``tests/test_equivalence.py``);
this measures whether the two codes also *learn* alike from the same data over many updates.
"""

from __future__ import annotations

import argparse
import csv
import io
import os
import pickle
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from sb3_tdmpc_pc2.atomic import write_atomically
from sb3_tdmpc_pc2.experiments.shared_noise import SharedNoise, drawing_from, share_our_noise, share_reference_noise

#: the quantities read off each agent at a row
QUANTITIES = ("q_scale", "q_mean", "q_std", "pi_log_prob", "pi_std")
AGENTS = ("reference", "our", "band")
COLUMNS = (
    "updates",
    *(f"{agent}_{quantity}" for agent in AGENTS for quantity in QUANTITIES),
    "reference_our_param_diff",
    "our_band_param_diff",
)
Q_DROPOUT_MODES = ("train", "always")


class _SameBatches:
    """Windows of our buffer, one per update from a stream of its own, in both codes' forms."""

    def __init__(self, buffer: Any, batch_size: int, seed: int) -> None:
        self.buffer, self.batch_size = buffer, batch_size
        self.state = np.random.RandomState(seed).get_state()  # SB3's buffers sample from np.random
        self.current: Any = None

    def next(self) -> Any:
        saved = np.random.get_state()
        np.random.set_state(self.state)
        try:
            self.current = self.buffer.sample(self.batch_size)
        finally:
            self.state = np.random.get_state()
            np.random.set_state(saved)
        return self.current

    def sample(self, *_: Any, **__: Any) -> Any:
        """The current batch: ``sample()`` of our buffer's interface (``_update`` calls it)."""
        return self.current

    def reference_sample(self) -> tuple[Any, ...]:
        """The current batch as the reference buffer's ``sample()``: (obs, action, mu, std, reward, task)."""
        data = self.current
        return data.observations, data.actions, data.plan_mean, data.plan_std, data.rewards, None

    def __getattr__(self, name: str) -> Any:
        return getattr(self.buffer, name)


class _ReferenceSampler:
    def __init__(self, batches: _SameBatches) -> None:
        self.sample = batches.reference_sample


def copy_weights_to_reference(world_model: Any, reference_model: Any) -> None:
    """Set the reference world model's parameters to ours (encoder, dynamics, reward, π, Q and target Q).

    :raises ValueError: where a shape does not match (the two were built at different sizes)
    """

    def copy(target: th.Tensor, source: th.Tensor, name: str) -> None:
        if target.shape != source.shape:
            raise ValueError(f"{name}: the reference has {tuple(target.shape)}, ours {tuple(source.shape)}.")
        with th.no_grad():
            target.copy_(source)

    pairs = (
        ("encoder", reference_model._encoder["state"], world_model.encoder),
        ("dynamics", reference_model._dynamics, world_model.dynamics),
        ("reward", reference_model._reward, world_model.reward),
        ("pi", reference_model._pi, world_model.pi),
    )
    for name, theirs, ours in pairs:
        their_params, our_params = list(theirs.parameters()), list(ours.parameters())
        if len(their_params) != len(our_params):
            raise ValueError(f"{name}: {len(their_params)} parameters in the reference, {len(our_params)} in ours.")
        for i, (target, source) in enumerate(zip(their_params, our_params, strict=True)):
            copy(target, source, f"{name}[{i}]")
    for name, theirs, ours in (
        ("Q", reference_model._Qs, world_model.q_ensemble),
        ("target Q", reference_model._target_Qs, world_model.target_q_ensemble),
    ):
        for target, source in zip(theirs.params, _ensemble_as_reference(ours), strict=True):
            copy(target, source, name)


def _ensemble_as_reference(ensemble: Any) -> list[th.Tensor]:
    """Our stacked Q ensemble's parameters in the reference's order and layout (per layer: weight
    ``(members, out, in)``, bias, LayerNorm weight and bias ``(members, out)``; the output layer has no LayerNorm)."""
    out = []
    for i, weight in enumerate(ensemble.weights):
        out.append(weight.permute(1, 2, 0) if i == 0 else weight.transpose(1, 2))
        out.append(ensemble.biases[i].squeeze(1))
        if i < len(ensemble.ln_weights):
            out += [ensemble.ln_weights[i].squeeze(1), ensemble.ln_biases[i].squeeze(1)]
    return out


def _reference_parameters(reference_model: Any) -> list[th.Tensor]:
    return [
        *reference_model._encoder["state"].parameters(),
        *reference_model._dynamics.parameters(),
        *reference_model._reward.parameters(),
        *reference_model._pi.parameters(),
        *reference_model._Qs.params,
    ]


def _our_parameters(world_model: Any) -> list[th.Tensor]:
    return [
        *world_model.encoder.parameters(),
        *world_model.dynamics.parameters(),
        *world_model.reward.parameters(),
        *world_model.pi.parameters(),
        *_ensemble_as_reference(world_model.q_ensemble),
    ]


def max_difference(first: Sequence[th.Tensor], second: Sequence[th.Tensor]) -> float:
    """The largest absolute entry-wise difference over two equally laid out parameter lists."""
    return max(float((a.detach() - b.detach()).abs().max()) for a, b in zip(first, second, strict=True))


def run(
    reference_path: Path,
    buffer_path: Path,
    actor_mode: str,
    updates: int,
    out: Path,
    env: str = "quadruped-walk",
    every: int = 250,
    seed: int = 0,
    conf_dir: Path = Path("zoo_configs/cpu_small"),
    init: str = "shared",
    noise: str = "shared",
    q_dropout: str = "train",
    band: bool = False,
) -> list[dict[str, float]]:
    """Update the agents ``updates`` times on ``buffer_path``'s data; write and return the rows.

    :raises ValueError: for an unknown ``actor_mode``, ``init``, ``noise`` or ``q_dropout``, or a buffer of
        another env's shapes
    """
    import gymnasium as gym

    import envs  # noqa: F401  (registers the DMControl IDs)
    from sb3_tdmpc_pc2 import TDMPC2, TDMPCPC2
    from sb3_tdmpc_pc2.benchmarks.reference_agent import ReferenceAgent, find_reference_package
    from sb3_tdmpc_pc2.experiments.reference_loop import small_settings
    from sb3_tdmpc_pc2.math import episode_discount, two_hot_inv
    from sb3_tdmpc_pc2.saving import restore_replay_buffer

    if actor_mode not in ("sac", "residual"):
        raise ValueError(f"--actor-mode {actor_mode!r}: choose sac (TD-MPC2) or residual (TD-M(PC)^2).")
    for flag, value, choices in (
        ("--init", init, ("shared", "own")),
        ("--noise", noise, ("shared", "own")),
        ("--q-dropout", q_dropout, Q_DROPOUT_MODES),
    ):
        if value not in choices:
            raise ValueError(f"{flag} {value!r}: choose one of {', '.join(choices)}.")
    root = str(find_reference_package(Path(reference_path)))
    if root not in sys.path:
        sys.path.insert(0, root)
    with open(buffer_path, "rb") as file:
        buffer = pickle.load(file)  # noqa: S301 -- a buffer this project's compare wrote
    restore_replay_buffer(buffer)
    gym_env = gym.make(env)
    obs_shape, action_shape = gym_env.observation_space.shape, gym_env.action_space.shape
    assert obs_shape is not None and action_shape is not None  # Box spaces (DMControl)
    obs_dim, action_dim = obs_shape[0], action_shape[0]
    if buffer.observations.shape[-1] != obs_dim or buffer.actions.shape[-1] != action_dim:
        raise ValueError(f"{buffer_path} holds {buffer.observations.shape[-1]}-D observations, {env} has {obs_dim}.")
    settings = small_settings(conf_dir, env)
    settings.setdefault("num_enc_layers", 2)
    batch_size = int(settings["batch_size"])
    episode_length = int(getattr(gym_env.unwrapped, "episode_length", 1000))
    reference = ReferenceAgent(Path(reference_path), obs_dim, action_dim, settings, seed=seed)
    agent = reference.agent
    agent.cfg.actor_mode = actor_mode
    agent.cfg.episode_length = episode_length
    agent.discount = agent._get_discount(episode_length)
    algorithm = TDMPCPC2 if actor_mode == "residual" else TDMPC2

    def our_model() -> Any:
        model = algorithm(
            "TDMPCPolicy",
            gym_env,
            seed=seed,
            batch_size=batch_size,
            horizon=settings["horizon"],
            num_samples=settings["num_samples"],
            num_elites=settings["num_elites"],
            num_pi_trajs=settings["num_pi_trajs"],
            iterations=settings["iterations"],
            discount=episode_discount(episode_length),
            learning_starts=0,
            buffer_size=batch_size + buffer.horizon,
            policy_kwargs=dict(
                latent_dim=settings["latent_dim"],
                mlp_dim=settings["mlp_dim"],
                enc_dim=settings["enc_dim"],
                num_q=settings["num_q"],
                compile=False,
                q_dropout=q_dropout,
            ),
        )
        if settings["num_q"] != 2 and noise == "shared":
            raise ValueError("--noise shared takes the two Q heads in order, which needs num_q = 2.")
        return model

    ours = our_model()
    batches = _SameBatches(buffer, batch_size, seed)
    ours.replay_buffer = batches
    if init == "shared":
        copy_weights_to_reference(ours.policy.world_model, agent.model)
    shared = SharedNoise(seed)
    if noise == "shared":
        share_reference_noise(agent, shared, q_dropout)
        share_our_noise(ours)
    other = None
    if band:
        other = our_model()
        other.policy.world_model.load_state_dict(ours.policy.world_model.state_dict())
        other.replay_buffer = _SameBatches(buffer, batch_size, seed + 1)
        if noise == "shared":
            share_our_noise(other)
    reference_sampler = _ReferenceSampler(batches)
    state = np.random.get_state()
    np.random.seed(seed + 10_000)
    probe = buffer.sample(256).observations[0]
    np.random.set_state(state)

    def our_row(model: Any) -> dict[str, float]:
        world_model = model.policy.world_model
        latent = world_model.encode(probe)
        policy = world_model.policy(latent)
        q = two_hot_inv(world_model.q_logits(latent, policy.action), world_model.bins).mean(0)
        return {
            "q_scale": float(model.policy.scale.value),
            "q_mean": float(q.mean()),
            "q_std": float(q.std()),
            "pi_log_prob": float(policy.log_prob.mean()),
            "pi_std": float(policy.log_std.exp().mean()),
        }

    def reference_row() -> dict[str, float]:
        model = agent.model
        z = model.encode(probe, None)
        _, pi, log_pi, log_std = model.pi(z, None)
        q = model.Q(z, pi, None, return_type="avg")
        return {
            "q_scale": float(agent.scale.value),
            "q_mean": float(q.mean()),
            "q_std": float(q.std()),
            "pi_log_prob": float(log_pi.mean()),
            "pi_std": float(log_std.exp().mean()),
        }

    def our_update(model: Any, done: int) -> None:
        shared.begin(done)
        model.policy.set_training_mode(True)
        model._update(batch_size)
        model.policy.set_training_mode(False)

    rows: list[dict[str, float]] = []
    with drawing_from(shared) if noise == "shared" else _no_change():
        for done in range(1, updates + 1):
            batches.next()
            shared.begin(done)
            agent.update(reference_sampler)
            our_update(ours, done)
            if other is not None:
                other.replay_buffer.next()
                our_update(other, done)
            if done % every == 0 or done == updates or done == 1:
                # the probes: each agent's with the same fixed noise, and no dropout (the reference's Q drops in
                # eval mode too)
                with th.no_grad():
                    with shared.probe():
                        values = {"reference": reference_row()}
                    with shared.probe():
                        values["our"] = our_row(ours)
                    if other is not None:
                        with shared.probe():
                            values["band"] = our_row(other)
                row: dict[str, float] = {"updates": float(done)}
                for name in AGENTS:
                    for quantity in QUANTITIES:
                        row[f"{name}_{quantity}"] = values.get(name, {}).get(quantity, float("nan"))
                our_params = _our_parameters(ours.policy.world_model)
                row["reference_our_param_diff"] = max_difference(_reference_parameters(agent.model), our_params)
                row["our_band_param_diff"] = (
                    max_difference(our_params, _our_parameters(other.policy.world_model))
                    if other is not None
                    else float("nan")
                )
                rows.append(row)
                print(", ".join(f"{key} {value:.4g}" for key, value in row.items()), flush=True)
    text = io.StringIO()
    writer = csv.DictWriter(text, COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows({**row, "updates": int(row["updates"])} for row in rows)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(out, lambda file: file.write(text.getvalue().encode()))
    return rows


@contextmanager
def _no_change() -> Iterator[None]:
    yield


#: a quantity "tracks" while the reference-ours difference stays below this fraction of the band's level
TRACKING_FRACTION = 0.1


def tracking_summary(path: Path) -> str:
    """How long the reference and ours track in a ``--band`` run's CSV, as a Markdown table.

    Per quantity (and the parameters): the band's level (the median over rows, after the first, of the difference
    between ours on the two batch streams), the largest reference-ours difference, the first row at which that
    difference exceeds :data:`TRACKING_FRACTION` of the band's level (where the two codes part), if any, and how
    many rows it exceeds it at.

    :raises ValueError: for a CSV without the band's columns (a run without ``--band``)
    """
    import pandas as pd

    table = pd.read_csv(path)
    if table["band_q_mean"].isna().all():
        raise ValueError(f"{path} has no band columns: rerun update_lockstep with --band.")
    pairs = [(quantity, f"reference_{quantity}", f"our_{quantity}", f"band_{quantity}") for quantity in QUANTITIES]
    lines = [
        f"`{path.name}`, {int(table['updates'].iloc[-1])} updates:",
        "",
        "| quantity | band level | largest reference - ours | parted at | rows apart | last: reference, ours, band |",
        "|---|---|---|---|---|---|",
    ]

    def line(name: str, pair: Any, band: Any, last: str) -> str:
        level = float(band.iloc[1:].median())
        parted = table["updates"][pair > TRACKING_FRACTION * level]
        where = f"{int(parted.iloc[0])} updates" if len(parted) else "not parted"
        return f"| {name} | {level:.3g} | {float(pair.max()):.3g} | {where} | {len(parted)} of {len(table)} | {last} |"

    for quantity, reference, ours, band in pairs:
        last = table.iloc[-1]
        values = f"{last[reference]:.4g}, {last[ours]:.4g}, {last[band]:.4g}"
        lines.append(line(quantity, (table[reference] - table[ours]).abs(), (table[ours] - table[band]).abs(), values))
    last = table.iloc[-1]
    values = f"{last['reference_our_param_diff']:.3g} (reference - ours), {last['our_band_param_diff']:.3g} (band)"
    lines.append(line("parameters (max abs)", table["reference_our_param_diff"], table["our_band_param_diff"], values))
    return "\n".join(lines) + "\n"


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_tdmpc_pc2.experiments.update_lockstep",
        description="The reference agent's updates and ours on the same saved replay data (the same batches; by "
        "default the same initial weights and the same noise): S_q, Q and pi over the updates, as CSV.",
    )
    parser.add_argument("--reference-path", type=Path, help="a checkout of tdmpc_square_public")
    parser.add_argument("--buffer", type=Path, help="a replay_buffer_N.pkl of a compare run")
    parser.add_argument("--env", default="quadruped-walk", help="the buffer's task (default quadruped-walk)")
    parser.add_argument("--actor-mode", choices=("sac", "residual"), default="sac")
    parser.add_argument("--updates", type=int, default=3000)
    parser.add_argument("--every", type=int, default=250)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--conf-dir", type=Path, default=Path("zoo_configs/cpu_small"))
    parser.add_argument(
        "--init", choices=("shared", "own"), default="shared", help="shared: the reference starts from our weights"
    )
    parser.add_argument(
        "--noise",
        choices=("shared", "own"),
        default="shared",
        help="shared: pi's noise and Q's dropout masks from one stream for both codes; own: each code's own draws",
    )
    parser.add_argument(
        "--q-dropout",
        choices=Q_DROPOUT_MODES,
        default="train",
        help="with --noise shared: train (ours: online Q heads in training only) or always (the reference's: every "
        "Q evaluation)",
    )
    parser.add_argument(
        "--band", action="store_true", help="also run our code on a second batch stream (the noise band)"
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--out", type=Path, help="the CSV file to write")
    parser.add_argument(
        "--summarize",
        type=Path,
        nargs="+",
        help="instead of a run: how long the reference and ours track in these --band runs' CSVs (Markdown)",
    )
    args = parser.parse_args(argv)
    if not args.summarize and (args.reference_path is None or args.buffer is None or args.out is None):
        parser.error("a run needs --reference-path, --buffer and --out (or give --summarize CSV ...)")
    return args


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(argv)
    if args.summarize:
        print("\n".join(tracking_summary(path) for path in args.summarize), end="")
        return
    os.environ.setdefault("MUJOCO_GL", "egl")
    from sb3_tdmpc_pc2.presets import choose_threads

    choose_threads(args.threads)
    run(
        args.reference_path,
        args.buffer,
        args.actor_mode,
        args.updates,
        args.out,
        args.env,
        args.every,
        args.seed,
        args.conf_dir,
        args.init,
        args.noise,
        args.q_dropout,
        args.band,
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
