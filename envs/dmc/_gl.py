"""Pick a headless OpenGL backend for dm-control before it is first imported."""

from __future__ import annotations

import ctypes.util
import os
import sys

#: ``MUJOCO_GL`` values tried, in order, on a Linux machine without a display, with the library each needs.
_HEADLESS_BACKENDS = (("egl", "EGL"), ("osmesa", "OSMesa"))


def configure_headless_gl() -> str | None:
    """Set ``MUJOCO_GL`` on a Linux machine without a display, unless the user has set it.

    dm-control defaults to GLFW, which needs a display: on a headless machine it warns at import and
    cannot render. This picks ``egl`` (libEGL, e.g. apt ``libegl1``) or else ``osmesa`` (apt
    ``libosmesa6``) when the library is installed, and ``disable`` (rendering raises a clear error)
    when neither is. It must run before ``dm_control`` is imported to take effect.

    :return: The ``MUJOCO_GL`` value now in effect, or ``None`` when it is left unset.
    """
    if "MUJOCO_GL" in os.environ:
        return os.environ["MUJOCO_GL"]
    has_display = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    if not sys.platform.startswith("linux") or has_display:
        return None
    backend = next((name for name, lib in _HEADLESS_BACKENDS if ctypes.util.find_library(lib)), "disable")
    os.environ["MUJOCO_GL"] = backend
    return backend
