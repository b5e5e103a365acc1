"""Several models' ``learn`` calls in one process, taking turns, with their plans and updates run as one computation.

:class:`Lockstep` runs one job per seed (typically a model's whole ``learn``, with its callbacks) in a thread of
its own. The threads take turns in a fixed order: one runs at a time, until it reaches a plan or an update
(:meth:`Lockstep.plan`, :meth:`Lockstep.update`, called by the model); then the next one runs. When the last seed
arrives, the :class:`~sb3_tdmpc_pc2.packing.SeedPack` runs the round for all of them at once, and the first seed
goes on with its share of the result. Everything between those points (env steps, the replay buffer, callbacks,
evaluations, checkpoints) is each model's own code, run as it would run alone.

Each seed keeps its own global random streams (NumPy's, Python's and torch's generators, the CPU's and the
models' CUDA device's, are swapped in with its turn). A model alone plans and updates on a torch stream of its own
(:mod:`sb3_tdmpc_pc2.random_streams`), a seed of a pack on the pack's: so everything else a seed draws (its
replay-buffer samples, seed-phase actions, the paper protocol's evaluation noise, its callbacks' draws) is what it
would draw alone, in the same order; only the plans' and updates' own draws differ (the pack's stream gives each
seed other draws than its training stream alone would). The order of turns is fixed, so a packed run repeats exactly.

Packing needs the seeds' calls to line up: the same number of plans and updates in the same order, which models
of one configuration trained for the same steps from the same step make. A seed that asks for an update while
another asks for a plan stops the pack with a :class:`LockstepError`.

When :meth:`Lockstep.run` returns (or raises), the pack ends: each model gets tensors of its own again (copies of its
slices of the stacks, :meth:`SeedPack.release <sb3_tdmpc_pc2.packing.SeedPack.release>`) and leaves the pack, so it
goes on alone (``model.learn(n, reset_num_timesteps=False)``), planning and updating on its own training stream.
"""

from __future__ import annotations

import random
import threading
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch as th

from sb3_tdmpc_pc2.buffer import TrajectorySamples
from sb3_tdmpc_pc2.packing import SeedPack
from sb3_tdmpc_pc2.policy import Act
from sb3_tdmpc_pc2.random_streams import TorchStream, default_generators, training_stream_seed


class LockstepError(RuntimeError):
    """The seeds of a pack stopped lining up (one planned while another updated, or one ended early)."""


class _Aborted(BaseException):
    """Raised in the other seeds' threads when one seed failed (not an ``Exception``: nothing should catch it)."""


RandomState = tuple[Any, Any, list[th.Tensor]]


def _random_state(device: th.device) -> RandomState:
    return np.random.get_state(), random.getstate(), [g.get_state() for g in default_generators(device)]


def _set_random_state(state: RandomState, device: th.device) -> None:
    np.random.set_state(state[0])
    random.setstate(state[1])
    for generator, torch_state in zip(default_generators(device), state[2], strict=True):
        generator.set_state(torch_state)


class Lockstep:
    """Seeds taking turns in threads, their plans and updates packed (see the module docstring).

    :param size: the number of seeds, P
    :param compile: ``torch.compile`` the packed plan and update; ``None``: as the models run theirs
    :param seed: seed of the pack's own stream (the packed plan's and update's draws), derived as a model's
        training stream is from its seed (:func:`~sb3_tdmpc_pc2.random_streams.training_stream_seed`)
    :param names: a name per seed (recorded by the runs of ``compare --pack``)
    """

    def __init__(
        self, size: int, compile: bool | None = None, seed: int = 0, names: Sequence[str] | None = None
    ) -> None:
        if size < 1:
            raise ValueError(f"A pack needs at least one seed, got {size}.")
        self.size = size
        self.names = list(names) if names is not None else [f"seed {index}" for index in range(size)]
        self.compile = compile
        self.models: list[Any] = [None] * size
        self.pack: SeedPack | None = None
        self._condition = threading.Condition()
        self._turn = 0
        self._active = [True] * size
        self._round: tuple[str, list[Any]] | None = None
        self._results: list[Any] = [None] * size
        self._generation = [0] * size  #: rounds each seed has been served
        self._error: BaseException | None = None
        self._interrupt = False
        self._stream_seed = training_stream_seed(seed)
        self._stream: TorchStream | None = None  # on the models' device, made at the first packed round
        self._states: list[RandomState | None] = [None] * size

    # ------------------------------------------------------------------ what the models call
    def join(self, seed: int, model: Any) -> None:
        """Make ``model`` the pack's seed ``seed``: its rollout plans and its updates go through the pack."""
        self.models[seed] = model
        model._pack_member = _Member(self, seed)

    def plan(self, seed: int, obs: th.Tensor, warm_start: th.Tensor, keep: th.Tensor) -> Act:
        return self._gather(seed, "plan", (obs, warm_start, keep))

    def update(self, seed: int, data: TrajectorySamples) -> dict[str, th.Tensor]:
        return self._gather(seed, "update", data)

    # ------------------------------------------------------------------ running
    def run(self, jobs: Sequence[Callable[[], Any]]) -> list[Any]:
        """Run ``jobs[i]`` as seed ``i`` (each joins its model with :meth:`join` before its first plan or update);
        return their results. The first exception of a job is raised here after every thread has stopped; a
        ``KeyboardInterrupt`` here (Ctrl-C) is raised inside every seed's job at its next turn, then here."""
        if len(jobs) != self.size:
            raise ValueError(f"Expected {self.size} jobs, got {len(jobs)}.")
        results: list[Any] = [None] * self.size
        threads = [
            threading.Thread(target=self._thread, args=(seed, job, results), name=f"pack-seed-{seed}", daemon=True)
            for seed, job in enumerate(jobs)
        ]
        for thread in threads:
            thread.start()
        try:
            for thread in threads:
                while thread.is_alive():
                    thread.join(0.2)
        except KeyboardInterrupt:
            with self._condition:
                self._interrupt = True
                self._condition.notify_all()
            for thread in threads:
                thread.join()
            raise
        finally:
            if not any(thread.is_alive() for thread in threads):
                self._end()
        if self._error is not None:
            raise self._error
        return results

    def _end(self) -> None:
        """End the pack (its threads have stopped): each model gets tensors of its own and leaves the pack."""
        if self.pack is not None:
            self.pack.release()
            self.pack = None
        for model in self.models:
            member = getattr(model, "_pack_member", None)
            if isinstance(member, _Member) and member.lockstep is self:
                model._pack_member = None

    def _thread(self, seed: int, job: Callable[[], Any], results: list[Any]) -> None:
        try:
            self._wait_turn(seed)
            results[seed] = job()
        except _Aborted:
            pass
        except BaseException as error:  # noqa: BLE001 - handed to the caller of run()
            with self._condition:
                if self._error is None and not isinstance(error, KeyboardInterrupt):
                    self._error = error
                self._condition.notify_all()
        finally:
            with self._condition:
                self._active[seed] = False
                if self._round is not None and self._error is None:
                    self._error = LockstepError(
                        f"seed {seed} ended while the others waited for a packed {self._round[0]}: the seeds' calls "
                        "do not line up (packing needs the same settings, steps and starting step for every seed)."
                    )
                if self._turn == seed:
                    self._pass_turn(seed)
                self._condition.notify_all()

    def _wait_turn(self, seed: int) -> None:
        with self._condition:
            while self._turn != seed:
                self._check(seed)
                self._condition.wait()
            self._check(seed)
            state = self._states[seed]
            if state is not None:
                _set_random_state(state, self.models[seed].device)

    def _check(self, seed: int) -> None:
        if self._error is not None:
            raise _Aborted()
        if self._interrupt:
            raise KeyboardInterrupt(f"pack seed {seed}")

    def _pass_turn(self, seed: int) -> None:
        """Give the turn to the next active seed after ``seed`` (wrapping around). Called with the lock held."""
        for step in range(1, self.size + 1):
            candidate = (seed + step) % self.size
            if self._active[candidate]:
                self._turn = candidate
                return
        self._turn = -1

    def _gather(self, seed: int, kind: str, payload: Any) -> Any:
        with self._condition:
            self._check(seed)
            if self._round is None:
                self._round = (kind, [None] * self.size)
            elif self._round[0] != kind:
                self._error = LockstepError(
                    f"seed {seed} asked for a packed {kind} while the seeds before it asked for a {self._round[0]}: "
                    "the seeds' calls do not line up."
                )
                self._condition.notify_all()
                raise self._error
            self._round[1][seed] = payload
            served = self._generation[seed]
            device = self.models[seed].device
            self._states[seed] = _random_state(device)
            last = all(not active or index <= seed for index, active in enumerate(self._active))
            if last:
                if any(active and self._round[1][i] is None for i, active in enumerate(self._active)):
                    self._error = LockstepError(f"a packed {kind} is missing seeds: the seeds' calls do not line up.")
                    self._condition.notify_all()
                    raise self._error
                kind, payloads = self._round
                self._round = None
                self._results = self._execute(kind, payloads)
                for index in range(self.size):
                    self._generation[index] += 1
            self._pass_turn(seed)
            self._condition.notify_all()
            while self._turn != seed or self._generation[seed] == served:
                self._check(seed)
                self._condition.wait()
            self._check(seed)
            _set_random_state(self._states[seed], device)  # type: ignore[arg-type]  # set above
            return self._results[seed]

    def _execute(self, kind: str, payloads: list[Any]) -> list[Any]:
        """Run one packed round (with the lock held, by the last seed's thread) on the pack's own stream."""
        if any(not active for active in self._active):
            raise LockstepError("a seed of the pack ended before the others: the seeds' calls do not line up.")
        if self.pack is None:
            compile = self.compile if self.compile is not None else bool(getattr(self.models[0], "_compiled", False))
            self.pack = SeedPack(self.models, compile=compile)
        if self._stream is None:
            self._stream = TorchStream(self._stream_seed, self.models[0].device)
        with self._stream:
            if kind == "plan":
                obs, warm, keep = (th.stack(parts) for parts in zip(*payloads, strict=True))
                decision = self.pack.plan(obs, warm, keep)
                return [Act(*(field[seed] for field in decision)) for seed in range(self.size)]
            return self.pack.update(payloads)


class _Member:
    """A model's handle on its pack: the seed index and the calls that route its plans and updates."""

    def __init__(self, lockstep: Lockstep, seed: int) -> None:
        self.lockstep, self.seed = lockstep, seed

    def plan(self, obs: th.Tensor, warm_start: th.Tensor, keep: th.Tensor) -> Act:
        return self.lockstep.plan(self.seed, obs, warm_start, keep)

    def update(self, data: TrajectorySamples) -> dict[str, th.Tensor]:
        return self.lockstep.update(self.seed, data)
