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


def select_backend() -> str:
    """Set ``MUJOCO_GL`` (if unset) to the first backend that renders; return the choice.

    A user's explicit ``MUJOCO_GL`` is kept. With a display, MuJoCo's own default (GLFW) is kept.
    Without one, EGL then OSMesa are probed in a subprocess (about 0.3 s, once per process). If
    neither works, ``MUJOCO_GL`` is set to ``disabled`` so that importing mujoco still succeeds for
    physics-only work; :func:`require_rendering` then raises with install hints.
    """
    chosen = os.environ.get("MUJOCO_GL")
    if chosen:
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
    if backend.lower() in ("disable", "disabled", "off", "false", "0"):
        raise RenderBackendError(
            f"no OpenGL backend for offscreen rendering (tried {', '.join(BACKENDS)}); "
            + INSTALL_HINT
        )
