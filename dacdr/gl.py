"""Choose MuJoCo's offscreen OpenGL backend before mujoco is first imported.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is imported, so this must run first:
EGL when libEGL is present, OSMesa as the fallback, and a clear error naming both when
neither is.  A ``MUJOCO_GL`` set by the user is kept.
"""

from __future__ import annotations

import ctypes.util
import os

from dacdr.errors import RunError

__all__ = ["select_gl"]


def select_gl(*, required: bool = True) -> str | None:
    """Set ``MUJOCO_GL`` (egl, else osmesa) unless already set; return the backend.

    With ``required=False`` a machine with neither library gets None instead of an error
    (the physics does not need OpenGL; only rendering does).
    """
    if "MUJOCO_GL" in os.environ:
        return os.environ["MUJOCO_GL"]
    if ctypes.util.find_library("EGL"):
        os.environ["MUJOCO_GL"] = "egl"
    elif ctypes.util.find_library("OSMesa"):
        os.environ["MUJOCO_GL"] = "osmesa"
    elif required:
        raise RunError("offscreen rendering needs EGL or OSMesa, and neither libEGL nor libOSMesa was found; "
                       "install Mesa's libegl1 (EGL) or libosmesa6 (OSMesa), or set MUJOCO_GL")
    else:
        return None
    return os.environ["MUJOCO_GL"]
