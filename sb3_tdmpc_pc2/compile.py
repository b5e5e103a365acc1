"""Optional ``torch.compile`` of the hot paths (the whole MPPI plan and both losses), with an eager fallback.

Inductor fuses the many small elementwise kernels (LayerNorm, Mish, SimNorm, two-hot, softmax) that
dominate the small models a CPU can train, and removes most of the per-operator Python overhead.
Compiled code keeps its on-disk caches in ``TORCHINDUCTOR_CACHE_DIR`` (default
``/tmp/torchinductor_$USER``): a later process with the same shapes compiles in a fraction of the
time. ``rm -rf /tmp/torchinductor_$USER`` clears them.

A compile happens inside the first call of a compiled function (and again for new shapes): within
:func:`announce_compiles` (``TDMPCPC2.learn`` and ``predict`` at ``verbose >= 1``) each one says when it starts and
how long it took, and :func:`compile_seconds` counts their time, which the pretraining burst's estimate of the
time left leaves out.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import pathlib
import shutil
import time
import warnings
from collections.abc import Callable, Hashable, Iterator
from typing import Any, TypeVar

import torch as th

F = TypeVar("F", bound=Callable[..., Any])
_NO_KEY: Hashable = object()  #: no guard key: Dynamo checks its guards at every call


def inductor_cache_dir() -> pathlib.Path:
    """Inductor's on-disk cache folder (``TORCHINDUCTOR_CACHE_DIR``, default ``/tmp/torchinductor_$USER``)."""
    from torch._inductor.runtime.cache_dir_utils import cache_dir

    return pathlib.Path(cache_dir())


def _marker(signature: Hashable) -> pathlib.Path:
    digest = hashlib.sha256(repr((th.__version__, signature)).encode()).hexdigest()[:24]
    return inductor_cache_dir() / "sb3_tdmpc_pc2" / f"{digest}.compiled"


def cache_is_warm(signature: Hashable) -> bool:
    """Whether a process compiled the graphs of ``signature`` (a configuration's shapes and settings) into
    Inductor's cache before (:func:`mark_cache_warm`): compiling again then costs seconds, not minutes."""
    return _marker(signature).exists()


def mark_cache_warm(signature: Hashable) -> None:
    """Record that the graphs of ``signature`` are in Inductor's cache (best effort: a read-only cache is fine)."""
    marker = _marker(signature)
    try:
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.touch()
    except OSError:
        pass


#: Whether compiles are announced (:func:`announce_compiles`), and the seconds of the calls that compiled.
_ANNOUNCE = [False]
_COMPILE_SECONDS = [0.0]
#: What the compiled functions are, for the announcements.
_LABELS = {
    "planned_action": "the planner",
    "_fused_update": "the update",
    "world_model_loss": "the world-model loss",
}


@contextlib.contextmanager
def announce_compiles(enabled: bool = True) -> Iterator[None]:
    """Within the block (when ``enabled``), each compile prints a line when it starts (the first call of a compiled
    function) and one with the seconds it took (also for a recompile, at new shapes)."""
    before = _ANNOUNCE[0]
    _ANNOUNCE[0] = enabled
    try:
        yield
    finally:
        _ANNOUNCE[0] = before


def compile_seconds() -> float:
    """Seconds spent in calls that compiled (each compiled function's first call, and the calls that compiled
    again) in this process so far: what to leave out of a rate measured over calls."""
    return _COMPILE_SECONDS[0]


def _graphs_compiled() -> int:
    """Dynamo's count of the graphs it compiled in this process."""
    return int(th._dynamo.utils.counters["stats"]["unique_graphs"])


def cxx_compiler_available() -> bool:
    """Whether Inductor finds a C++ compiler (``$CXX``, ``g++``, ``clang++`` or ``c++``), which it needs on CPU."""
    candidates = [os.environ.get("CXX"), "g++", "clang++", "c++"]
    return any(shutil.which(name) for name in candidates if name)


def compile_options(device: th.device | str | None) -> dict[str, Any]:
    """Inductor options per device.

    ``fallback_random``: random numbers come from PyTorch's own generators, as in eager mode, so the
    compiled functions make the same draws as the eager ones (equal results for equal seeds, and
    deterministic planning stays repeatable). On CPU, ``cpp_wrapper``: the generated kernels are called
    from C++ rather than from a Python frame per kernel (a third faster again for the small models).

    No size, alignment or scalar asserts in the generated code: they re-check every input's sizes and strides
    at each call (~220 tensors for a whole update), which Dynamo's guards already check, as does the
    ``guard_key`` of :func:`maybe_compile` when the guards are skipped. Without them a cpu_small plan and update
    are ~5 % faster and compile ~10 % sooner.
    """
    device = th.device(device) if device is not None else th.device("cpu")
    options: dict[str, Any] = {
        "fallback_random": True,
        "size_asserts": False,
        "alignment_asserts": False,
        "scalar_asserts": False,
    }
    if device.type == "cpu":
        options["cpp_wrapper"] = True
    return options


#: Inductor cache-lock timeouts after which :func:`maybe_compile` stops retrying and stays eager.
MAX_LOCK_TIMEOUTS = 3


def _is_cache_lock_timeout(error: BaseException) -> bool:
    """Whether ``error`` (or an error it wraps) is Inductor's timeout waiting for a cache file lock."""
    while error is not None:
        if "lock" in str(error) and "could not be acquired" in str(error):
            return True
        error = error.__cause__ or error.__context__  # type: ignore[assignment]  # walks to None
    return False


def _run(fn: Callable[..., Any], args: Any, kwargs: Any, trace_autograd: bool, skip_guards: bool) -> Any:
    with contextlib.ExitStack() as stack:
        # The config only matters when Dynamo traces, which a call with its guards skipped never does (a
        # cache miss is refused and rerun guarded); patching it costs ~10 us a call.
        if trace_autograd and not skip_guards:
            stack.enter_context(th._dynamo.config.patch(trace_autograd_ops=True))
        if skip_guards:
            stack.enter_context(th.compiler.set_stance(skip_guard_eval_unsafe=True))
        return fn(*args, **kwargs)


def maybe_compile(
    fn: F,
    enabled: bool,
    device: th.device | str | None = None,
    trace_autograd: bool = False,
    guard_key: Callable[..., Hashable] | None = None,
) -> F:
    """``torch.compile(fn)`` when ``enabled``; if compiling or running the compiled function fails
    (no C++ compiler, an unsupported backend, ...), warn once and run ``fn`` eagerly from then on.

    ``trace_autograd``: trace ``torch.autograd.grad`` calls into the graph (Dynamo's
    ``trace_autograd_ops``) instead of breaking the graph at them, so that a whole update is one graph.

    ``guard_key(*args, **kwargs)``: a cheap, hashable summary of everything the compiled graph assumes
    of its inputs (shapes, modes, hyperparameters, the objects whose tensors it reads). While it equals
    the key of the previous call, Dynamo's own guards (hundreds of tensor checks for a whole update, a
    tenth of a small model's step) are skipped (``skip_guard_eval_unsafe``); a new key runs them, and
    recompiles if they fail.

    Shapes are static (``dynamic=False``): each new batch shape compiles once more, and after
    ``torch._dynamo.config.recompile_limit`` (8) shapes or model instances the function runs eagerly
    for new ones (``torch._dynamo.reset()`` between models forgets the old graphs).

    A timeout on Inductor's cache lock (another process compiling the same graph held it too long, e.g.
    while suspended) is transient: that call runs eagerly and the next compiles again, up to
    :data:`MAX_LOCK_TIMEOUTS` times; any other failure falls back to eager for good.
    """
    if not enabled:
        return fn
    current: list[Callable[..., Any]] = [th.compile(fn, dynamic=False, options=compile_options(device))]
    last_key: list[Hashable] = [_NO_KEY]
    lock_timeouts = [0]
    called = [False]
    label = _LABELS.get(fn.__name__, fn.__name__)

    @functools.wraps(fn)
    def call(*args: Any, **kwargs: Any) -> Any:
        if current[0] is fn:
            return fn(*args, **kwargs)
        key = guard_key(*args, **kwargs) if guard_key is not None else _NO_KEY
        trusted = key is not _NO_KEY and key == last_key[0]
        first, graphs, start = not called[0], _graphs_compiled(), time.perf_counter()
        if first:
            called[0] = True
            if _ANNOUNCE[0]:
                print(
                    f"Compiling {label} (torch.compile): this call takes up to a few minutes (seconds once "
                    "Inductor's cache is warm); policy_kwargs=dict(compile=False) keeps it eager.",
                    flush=True,
                )
        try:
            try:
                result = _run(current[0], args, kwargs, trace_autograd, trusted)
            except RuntimeError as refused:
                if not trusted or "skip_guard_eval_unsafe" not in str(refused):
                    raise
                # The key missed something the guards check, and Dynamo refuses to recompile without guards
                # (before running anything): run guarded, which recompiles if it must.
                result = _run(current[0], args, kwargs, trace_autograd, False)
            last_key[0] = key
            if first or _graphs_compiled() != graphs:
                seconds = time.perf_counter() - start
                _COMPILE_SECONDS[0] += seconds
                if _ANNOUNCE[0]:
                    again = "" if first else " again (new shapes or a new model)"
                    print(f"Compiled {label}{again} in {seconds:.1f} s.", flush=True)
            return result
        except Exception as error:  # noqa: BLE001 - any compiler failure falls back to eager
            if _is_cache_lock_timeout(error) and lock_timeouts[0] < MAX_LOCK_TIMEOUTS:
                # Another process held Inductor's cache lock for longer than its timeout (it compiles the same
                # graph, or was suspended meanwhile): transient, so this call runs eagerly and the next compiles.
                lock_timeouts[0] += 1
                warnings.warn(
                    f"torch.compile of {fn.__name__} timed out on Inductor's cache lock ({error!r}); this call "
                    "runs eagerly and the next one compiles again.",
                    stacklevel=2,
                )
                return fn(*args, **kwargs)
            warnings.warn(f"torch.compile of {fn.__name__} failed ({error!r}); running it eagerly.", stacklevel=2)
            current[0] = fn
            call.fell_back = True  # type: ignore[attr-defined]  # a flag on the function object
            return fn(*args, **kwargs)

    call.fell_back = False  # type: ignore[attr-defined]  # a flag on the function object
    return call  # type: ignore[return-value]  # functools.wraps: it stands for fn, same signature
