"""Release our environments' OpenGL renderers before the EGL display goes away at interpreter exit.

dm-control and mujoco each open the same EGL display and terminate it in an exit handler. Handlers run
last-registered first, so when a DMControl env and an H1-hand env have both rendered, one library
terminates the display while the other's contexts are still alive; freeing those then prints a
screenful of ``EGLError: EGL_BAD_DISPLAY``. Closing our renderers first avoids it.
"""

from __future__ import annotations

import atexit
import weakref
from typing import Any

_rendering: weakref.WeakSet[Any] = weakref.WeakSet()


def release_at_exit(env: Any) -> None:
    """Close ``env`` (which must free its renderer in ``close()``) at exit, before any library's own handler.

    Call it right after the env's renderer is created: the handler is registered anew each time, so it is
    the last one registered and therefore the first to run.
    """
    _rendering.add(env)
    atexit.unregister(_close_all)
    atexit.register(_close_all)


def _close_all() -> None:
    for env in list(_rendering):
        try:
            env.close()
        except Exception:  # noqa: BLE001 - at exit a failing close must not hide the others (or print tracebacks)
            pass
