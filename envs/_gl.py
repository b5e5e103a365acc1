"""Pick a headless OpenGL backend before dm-control or mujoco is first imported.

Both read ``MUJOCO_GL`` once, at import, to choose their OpenGL context (GLFW when it is unset, which needs
a display). :mod:`envs.dmc.env` and :mod:`envs.h1hand.env` call :func:`configure_headless_gl` before they
import them, so that ``render_mode="rgb_array"`` works on a machine without a display.
"""

from __future__ import annotations

import ctypes.util
import os
import sys

#: ``MUJOCO_GL`` values tried, in order, on a Linux machine without a display, with the library each needs.
_HEADLESS_BACKENDS = (("egl", "EGL"), ("osmesa", "OSMesa"))


def _headless() -> bool:
    """Whether this is a Linux machine without an X11 or Wayland display."""
    has_display = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    return sys.platform.startswith("linux") and not has_display


def configure_headless_gl() -> str | None:
    """Set ``MUJOCO_GL`` on a Linux machine without a display, unless the user has set it.

    This picks ``egl`` (libEGL, e.g. apt ``libegl1``) or else ``osmesa`` (apt ``libosmesa6``) when the
    library is installed, and ``disable`` (rendering raises a clear error) when neither is. It must run
    before ``dm_control`` or ``mujoco`` is imported to take effect (see :func:`check_mujoco_gl`).

    :return: The ``MUJOCO_GL`` value now in effect, or ``None`` when it is left unset.
    """
    if "MUJOCO_GL" in os.environ:
        return os.environ["MUJOCO_GL"]
    if not _headless():
        return None
    backend = next((name for name, lib in _HEADLESS_BACKENDS if ctypes.util.find_library(lib)), "disable")
    os.environ["MUJOCO_GL"] = backend
    return backend


def check_mujoco_gl() -> None:
    """Before mujoco's first renderer: refuse a GL context that cannot work here, with the fix.

    When ``mujoco`` was imported before :func:`configure_headless_gl` ran (a script that imports mujoco
    first), it has chosen GLFW, which needs a display; rendering would then fail with mujoco's
    ``FatalError`` ("an OpenGL platform library has not been loaded").

    :raises RuntimeError: mujoco chose a context other than the ``MUJOCO_GL`` now set, without a display
    """
    gl_context = sys.modules.get("mujoco.rendering.classic.gl_context")
    chosen = getattr(gl_context, "_MUJOCO_GL", None)  # what mujoco read at import
    wanted = os.environ.get("MUJOCO_GL", "").lower().strip()
    if chosen is None or chosen == wanted or not _headless():
        return
    raise RuntimeError(
        f"mujoco was imported before a headless OpenGL backend was chosen (it read MUJOCO_GL={chosen!r}, which "
        f"needs a display; MUJOCO_GL is now {wanted!r}), so it cannot render here. Set MUJOCO_GL=egl (or osmesa) "
        "before Python starts, or import envs (or make the env) before importing mujoco."
    )
