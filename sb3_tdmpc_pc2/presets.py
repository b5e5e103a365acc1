"""Named configurations of :class:`~sb3_tdmpc_pc2.TDMPCPC2` and :class:`~sb3_tdmpc_pc2.TDMPC2`.

``TDMPCPC2(env, preset="cpu-demo")`` starts from the preset's keywords; keywords given explicitly
override them (``policy_kwargs`` is merged key by key, and an explicit ``model_size`` replaces the
preset's architecture sizes). ``PRESETS`` lists them; :func:`get_preset` returns a copy to inspect or
splat. The same name works in an rl-zoo3 config (``preset: cpu-demo``).

Small models (a preset's, ``cpu_small``'s, the 1M size) run fastest on one torch thread: their matrix products
are too small to split across cores, and an oversubscribed core stalls every thread. :func:`torch_threads` is the
rule that ``learn`` and ``predict`` follow (``num_threads="auto"``): one thread for a small model, unless the user
chose a count (:func:`threads_chosen`), restored afterwards.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import inspect
import os
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import torch as th

from sb3_tdmpc_pc2.world_model import MODEL_SIZES, ModelSize

#: Architecture sizes that ``policy_kwargs`` may hold (they override ``model_size``).
ARCHITECTURE_KEYS = ("latent_dim", "mlp_dim", "enc_dim", "num_enc_layers", "num_q", "simnorm_dim")

PRESETS: dict[str, dict[str, Any]] = {
    # Learns Pendulum-v1 in a minute or two on one CPU core (`python -m sb3_tdmpc_pc2 --tiny`): a world model of
    # about 80k parameters, an eighth of the paper's MPPI population, 3 iterations, a 300-update burst.
    "cpu-demo": dict(
        model_size=1,
        batch_size=64,
        num_samples=64,
        num_elites=8,
        num_pi_trajs=4,
        iterations=3,
        pretrain_steps=300,
        policy_kwargs=dict(latent_dim=32, mlp_dim=64, enc_dim=64, num_q=2),
    ),
}

Init = TypeVar("Init", bound=Callable[..., None])


def get_preset(name: str) -> dict[str, Any]:
    """A copy of the keywords of preset ``name``.

    :raises ValueError: for an unknown name (the message lists the known ones)
    """
    if name not in PRESETS:
        raise ValueError(f"Unknown preset {name!r}; choose one of {sorted(PRESETS)}, or pass the keywords yourself.")
    return copy.deepcopy(PRESETS[name])


def apply_preset(name: str, explicit: dict[str, Any]) -> dict[str, Any]:
    """The constructor keywords of preset ``name`` overridden by the ``explicit`` ones."""
    keywords = get_preset(name)
    policy_kwargs = keywords.pop("policy_kwargs", {})
    if "model_size" in explicit:  # an explicit size wins over the preset's architecture as a whole
        policy_kwargs = {key: value for key, value in policy_kwargs.items() if key not in ARCHITECTURE_KEYS}
    policy_kwargs.update(explicit.get("policy_kwargs") or {})
    keywords.update(explicit)
    if policy_kwargs:
        keywords["policy_kwargs"] = policy_kwargs
    return keywords


def accepts_preset(init: Init) -> Init:
    """Decorate an ``__init__`` with a ``preset`` keyword so that it starts from that preset's keywords.

    Only the keywords the caller passed override the preset (an explicit value equal to the default
    still counts as given), which is why this binds the call instead of comparing with defaults.
    """
    signature = inspect.signature(init)

    @functools.wraps(init)
    def wrapper(self: Any, *args: Any, **kwargs: Any) -> None:
        bound = signature.bind(self, *args, **kwargs)
        name = bound.arguments.pop("preset", None)
        if name is None:
            return init(self, *args, **kwargs)
        explicit = {key: value for key, value in bound.arguments.items() if key != "self"}
        return init(self, **apply_preset(name, explicit))

    return wrapper  # type: ignore[return-value]  # functools.wraps: it stands for init, same signature


#: torch's thread count when this package was imported: another count later is one that someone chose.
_IMPORT_THREADS = th.get_num_threads()
#: Whether :func:`choose_threads` was called (a command line's ``--threads``/``--num-threads``).
_chosen = False


def small_model(size: ModelSize) -> bool:
    """Whether a world model is no larger than the 1M size in any dimension (a preset's, ``cpu_small``'s): one
    torch thread is then faster than several."""
    one = MODEL_SIZES[1]
    return all(getattr(size, name) <= getattr(one, name) for name in ("enc_dim", "mlp_dim", "latent_dim"))


def choose_threads(n: int) -> None:
    """Set torch's thread count as the user's choice, which ``learn`` and ``predict`` then keep even where it equals
    torch's default (the command lines' ``--threads N`` and ``--num-threads N``)."""
    global _chosen
    th.set_num_threads(n)
    _chosen = True


def threads_chosen() -> bool:
    """Whether torch's thread count is the user's: set by :func:`choose_threads`, changed since this package was
    imported (``torch.set_num_threads``), or given by ``OMP_NUM_THREADS``/``MKL_NUM_THREADS``."""
    named = any(os.environ.get(name) for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"))
    return _chosen or named or th.get_num_threads() != _IMPORT_THREADS


@contextlib.contextmanager
def torch_threads(size: ModelSize, num_threads: int | str | None = "auto") -> Iterator[None]:
    """Run the block (a ``learn``, a ``predict``) on ``num_threads`` torch threads, and restore the count after it.

    :param num_threads: ``"auto"``: 1 for a :func:`small_model` unless :func:`threads_chosen`, else as it is; an
        int: that many; ``None``: as it is
    """
    if num_threads == "auto":
        num_threads = 1 if small_model(size) and not threads_chosen() else None
    before = th.get_num_threads()
    if num_threads is None or num_threads == before:
        yield
        return
    th.set_num_threads(int(num_threads))
    try:
        yield
    finally:
        th.set_num_threads(before)
