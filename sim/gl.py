"""Choose MuJoCo's OpenGL backend before ``mujoco`` is imported.

MuJoCo reads ``MUJOCO_GL`` once, when the ``mujoco`` package is imported, so the choice has to be
made first. Headless machines (CI, servers) have no display: EGL (Mesa's software renderer works)
is the default, OSMesa the fallback. If the user set ``MUJOCO_GL`` we respect it untouched.

When nothing works, :class:`RenderBackendError` says what to install; the CLI maps it to exit
code 3.
"""

from __future__ import annotations

import os
import subprocess
import sys

BACKENDS = ("egl", "osmesa")
INSTALL_HINT = (
    "install Mesa's EGL (Debian: apt-get install libegl1 libgl1-mesa-dri) or OSMesa "
    "(apt-get install libosmesa6), or set MUJOCO_GL=egl|osmesa|glfw"
)

_PROBE = (
    "import mujoco\n"
    "ctx = mujoco.GLContext(8, 8)\n"
    "ctx.make_current()\n"
    "ctx.free()\n"
)


class RenderBackendError(RuntimeError):
    """No OpenGL backend can render offscreen on this machine."""


def _backend_works(name: str) -> bool:
    env = dict(os.environ, MUJOCO_GL=name)
    if name == "osmesa":
        env.setdefault("PYOPENGL_PLATFORM", "osmesa")
    try:
        result = subprocess.run(
            [sys.executable, "-c", _PROBE], env=env, capture_output=True, timeout=60
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return result.returncode == 0


_OFF = ("disable", "disabled", "off", "false", "0")
_invalid_choice: str | None = None  # a MUJOCO_GL the user set that MuJoCo would refuse


def valid_backends() -> tuple[str, ...]:
    """The rendering ``MUJOCO_GL`` values both MuJoCo's bindings and dm_control accept (exactly,
    lower case; dm_control refuses ``glx`` and ``EGL``), besides the ones that turn rendering
    off and the enable-synonyms."""
    return ("egl", "osmesa", "glfw")


def invalid_backend_error() -> str | None:
    """The one-line error for a ``MUJOCO_GL`` that MuJoCo would refuse (None if it is fine)."""
    if _invalid_choice is None:
        return None
    return (f"MUJOCO_GL={_invalid_choice!r} is not a rendering backend both MuJoCo and "
            f"dm_control accept; allowed: {', '.join(valid_backends())} or disabled (or leave "
            "it unset to pick one)")


def select_backend() -> str:
    """Set ``MUJOCO_GL`` (if unset) to the first backend that renders; return the choice.

    A user's explicit ``MUJOCO_GL`` is kept. With a display, MuJoCo's own default (GLFW) is kept.
    Without one, EGL then OSMesa are probed in a subprocess (about 0.3 s, once per process). If
    neither works, ``MUJOCO_GL`` is set to ``disabled`` so that importing mujoco still succeeds for
    physics-only work; :func:`require_rendering` then raises with install hints. So does a
    ``MUJOCO_GL`` that MuJoCo would refuse at import (a traceback otherwise): it is replaced by
    ``disabled`` and named in the error (:func:`invalid_backend_error`; the CLI stops on it).
    """
    global _invalid_choice
    chosen = os.environ.get("MUJOCO_GL")
    if chosen:
        if chosen not in (*_OFF, "enable", "enabled", "on", "true", "1", *valid_backends()):
            _invalid_choice = chosen
            os.environ["MUJOCO_GL"] = "disabled"
            return "disabled"
        return chosen
    if sys.platform != "linux" or os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return ""
    for name in BACKENDS:
        if _backend_works(name):
            os.environ["MUJOCO_GL"] = name
            if name == "osmesa":
                os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
            return name
    os.environ["MUJOCO_GL"] = "disabled"
    return "disabled"


def require_rendering() -> None:
    """Raise :class:`RenderBackendError` when offscreen rendering was found impossible."""
    backend = os.environ.get("MUJOCO_GL", "")
    if _invalid_choice is not None:
        raise RenderBackendError(invalid_backend_error())
    if backend.lower() in _OFF:
        raise RenderBackendError(
            f"no OpenGL backend for offscreen rendering (tried {', '.join(BACKENDS)}); "
            + INSTALL_HINT
        )
