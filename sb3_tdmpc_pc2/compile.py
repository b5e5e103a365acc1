"""Optional ``torch.compile`` of the hot paths (the whole MPPI plan and both losses), with an eager fallback.

Inductor fuses the many small elementwise kernels (LayerNorm, Mish, SimNorm, two-hot, softmax) that
dominate the small models a CPU can train, and removes most of the per-operator Python overhead.
Compiled code keeps its on-disk caches in ``TORCHINDUCTOR_CACHE_DIR`` (default
``/tmp/torchinductor_$USER``): a later process with the same shapes compiles in a fraction of the
time. ``rm -rf /tmp/torchinductor_$USER`` clears them.
"""

from __future__ import annotations

import functools
import os
import shutil
import warnings
from typing import Any, Callable, TypeVar

import torch as th

F = TypeVar("F", bound=Callable[..., Any])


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
    """
    device = th.device(device) if device is not None else th.device("cpu")
    options: dict[str, Any] = {"fallback_random": True}
    if device.type == "cpu":
        options["cpp_wrapper"] = True
    return options


def maybe_compile(fn: F, enabled: bool, device: th.device | str | None = None) -> F:
    """``torch.compile(fn)`` when ``enabled``; if compiling or running the compiled function fails
    (no C++ compiler, an unsupported backend, ...), warn once and run ``fn`` eagerly from then on.

    Shapes are static (``dynamic=False``): each new batch shape compiles once more, and after
    ``torch._dynamo.config.recompile_limit`` (8) shapes or model instances the function runs eagerly
    for new ones (``torch._dynamo.reset()`` between models forgets the old graphs).
    """
    if not enabled:
        return fn
    current: list[Callable[..., Any]] = [th.compile(fn, dynamic=False, options=compile_options(device))]

    @functools.wraps(fn)
    def call(*args: Any, **kwargs: Any) -> Any:
        if current[0] is fn:
            return fn(*args, **kwargs)
        try:
            return current[0](*args, **kwargs)
        except Exception as error:  # noqa: BLE001 - any compiler failure falls back to eager
            warnings.warn(f"torch.compile of {fn.__name__} failed ({error!r}); running it eagerly.", stacklevel=2)
            current[0] = fn
            call.fell_back = True  # type: ignore[attr-defined]
            return fn(*args, **kwargs)

    call.fell_back = False  # type: ignore[attr-defined]
    return call  # type: ignore[return-value]
