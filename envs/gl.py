"""Pick a headless OpenGL backend for MuJoCo before anything imports a renderer.

Order: the user's ``MUJOCO_GL`` if set, else ``egl``, else ``osmesa``. The choice must be made
before ``dm_control`` or a MuJoCo renderer is imported, so ``moto_rl.envs`` calls
:func:`select_gl_backend` on import.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os

logger = logging.getLogger(__name__)

INSTALL_HINT = (
    "no headless OpenGL backend works: install EGL (Debian: `apt-get install libegl1 libegl-mesa0 "
    "libgl1-mesa-dri libgbm1`) or OSMesa (`apt-get install libosmesa6`), or set MUJOCO_GL yourself"
)

_LIBS = {"egl": ("EGL", "libEGL.so.1"), "osmesa": ("OSMesa", "libOSMesa.so.8")}


def _loadable(backend: str) -> bool:
    name, soname = _LIBS[backend]
    for candidate in (soname, ctypes.util.find_library(name)):
        if not candidate:
            continue
        try:
            ctypes.CDLL(candidate)
            return True
        except OSError:
            continue
    return False


def select_gl_backend() -> str | None:
    """Set ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM``) to a backend whose library loads."""
    chosen = os.environ.get("MUJOCO_GL")
    if chosen:
        return chosen
    for backend in ("egl", "osmesa"):
        if _loadable(backend):
            os.environ["MUJOCO_GL"] = backend
            os.environ.setdefault("PYOPENGL_PLATFORM", backend)
            logger.debug("MUJOCO_GL=%s selected", backend)
            return backend
    logger.warning(INSTALL_HINT)
    return None


def render_error(exc: BaseException) -> RuntimeError:
    """Wrap a renderer failure in an error that says what to install."""
    return RuntimeError(f"rendering failed with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r} "
                        f"({type(exc).__name__}: {exc}); {INSTALL_HINT}")
