"""Choose MuJoCo's OpenGL backend before MuJoCo is imported.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported (that import
also loads PyOpenGL for the chosen platform), so the choice cannot be changed
later in the same process. :func:`ensure_backend` therefore runs before the
first ``import mujoco`` of every render path:

* ``MUJOCO_GL`` set to anything but ``egl`` (``osmesa``, ``glfw``, ``glx``):
  honoured as it is, no probe.
* ``egl`` (the default that ``sim/__init__.py`` sets): a child process makes a
  1 x 1 EGL context exactly as ``mujoco.Renderer`` would; if that fails, the
  same probe is tried with ``osmesa`` and ``MUJOCO_GL`` is switched to it.
  The answer is kept in ``VINEBENCH_GL_OK`` so child processes skip the probe
  (about 0.3 s).

If ``mujoco`` was imported before ``sim`` with ``MUJOCO_GL`` unset (so GLFW,
which needs a display), the EGL context class is swapped in instead, as long as
PyOpenGL is not loaded yet.

A probe in a child process is the only safe test: a failed EGL attempt in this
process would leave PyOpenGL bound to EGL.
"""

from __future__ import annotations

import os
import subprocess
import sys

_PROBE = (
    "import mujoco\n"
    "from mujoco.rendering.classic.gl_context import GLContext\n"
    "c = GLContext(1, 1)\n"
    "c.make_current()\n"
    "c.free()\n"
)


class BackendError(RuntimeError):
    """No OpenGL backend could make an offscreen context."""


def _probe(backend: str) -> bool:
    env = dict(os.environ, MUJOCO_GL=backend)
    env.pop("PYOPENGL_PLATFORM", None)
    try:
        res = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return res.returncode == 0


def quiet_log() -> None:
    """Keep MuJoCo's warnings on the console only: by default it also appends them to
    ``MUJOCO_LOG.TXT`` in the working folder, which is the user's, not ours."""
    import mujoco

    if not hasattr(mujoco, "MjLogConfig"):  # MuJoCo before 3.4: a warning handler replaces the file log
        mujoco.set_mju_user_warning(lambda message: print(f"MuJoCo warning: {message}", file=sys.stderr))
        return
    config = mujoco.MjLogConfig.get()
    if config.logto_file:
        config.logto_file = False
        mujoco.MjLogConfig.set(config)


def ensure_backend() -> str:
    """Return the OpenGL backend MuJoCo will use, falling back from EGL to OSMesa if EGL cannot render.
    MuJoCo's log file is turned off (:func:`quiet_log`) once the backend is chosen.

    Raises :class:`BackendError` when neither works (the message says what to install).
    """
    backend = _choose_backend()
    quiet_log()
    return backend


def _choose_backend() -> str:
    backend = os.environ.get("MUJOCO_GL", "egl").strip().lower() or "egl"
    os.environ["MUJOCO_GL"] = backend
    if backend != "egl" or os.environ.get("VINEBENCH_GL_OK") == backend:
        return backend
    if "mujoco" in sys.modules:
        return _late_backend(backend)
    if _probe("egl"):
        os.environ["VINEBENCH_GL_OK"] = "egl"
        return "egl"
    if _probe("osmesa"):
        os.environ["MUJOCO_GL"] = "osmesa"
        os.environ["VINEBENCH_GL_OK"] = "osmesa"
        print("vinebench: EGL cannot make an OpenGL context here; rendering with OSMesa (slower)", file=sys.stderr)
        return "osmesa"
    raise BackendError(
        "no OpenGL backend for offscreen rendering: EGL and OSMesa both failed "
        "(install libegl1 + libgl1-mesa-dri, or libosmesa6, or set MUJOCO_GL=glfw with a display)"
    )


def _late_backend(wanted: str) -> str:
    """MuJoCo was imported before this module: use ``wanted`` if MuJoCo has no usable backend yet.

    ``import mujoco`` with ``MUJOCO_GL`` unset picks GLFW, which needs a display;
    if PyOpenGL is not loaded yet the EGL context class can still be swapped in.
    """
    from mujoco.rendering.classic import gl_context

    loaded = getattr(gl_context, "_MUJOCO_GL", wanted) or "glfw"
    if loaded == wanted or loaded not in ("glfw", "enable", "enabled", "on", "true", "1") or os.environ.get("DISPLAY"):
        return loaded
    if "OpenGL" in sys.modules:
        return loaded
    os.environ.setdefault("PYOPENGL_PLATFORM", wanted)
    if wanted == "egl":
        from mujoco.egl import GLContext
    else:
        from mujoco.osmesa import GLContext
    gl_context.GLContext = GLContext
    return wanted
