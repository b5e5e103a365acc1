"""Optional ``torch.compile`` of the hot paths, with an eager fallback."""

from __future__ import annotations

import functools
import warnings
from typing import Any, Callable, TypeVar

import torch as th

F = TypeVar("F", bound=Callable[..., Any])


def maybe_compile(fn: F, enabled: bool) -> F:
    """``torch.compile(fn)`` when ``enabled``; if compiling or running the compiled function fails
    (no C++ compiler, an unsupported backend, ...), warn once and run ``fn`` eagerly from then on."""
    if not enabled:
        return fn
    current: list[Callable[..., Any]] = [th.compile(fn, dynamic=False)]

    @functools.wraps(fn)
    def call(*args: Any, **kwargs: Any) -> Any:
        if current[0] is fn:
            return fn(*args, **kwargs)
        try:
            return current[0](*args, **kwargs)
        except Exception as error:  # noqa: BLE001 - any compiler failure falls back to eager
            warnings.warn(f"torch.compile of {fn.__name__} failed ({error!r}); running it eagerly.", stacklevel=2)
            current[0] = fn
            return fn(*args, **kwargs)

    return call  # type: ignore[return-value]
