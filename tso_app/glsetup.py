"""Pick MuJoCo's OpenGL backend before anything imports ``mujoco``.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported, and its EGL / OSMesa
contexts need ``PYOPENGL_PLATFORM`` to match; so this runs first thing in the CLI (and in
tests' conftest), never later.
"""

from __future__ import annotations

import os
import sys
import warnings

BACKENDS = ("auto", "egl", "osmesa", "glfw")

# PyOpenGL platform each backend needs; glfw uses the windowing system's default.
_PYOPENGL = {"egl": "egl", "osmesa": "osmesa"}


def choose_gl_backend(preference: str = "auto") -> str:
    """Set MUJOCO_GL (and PYOPENGL_PLATFORM) and return the backend in effect.

    An MUJOCO_GL already set in the environment wins: the person running us chose it.
    "auto" means glfw when there is a screen (DISPLAY or WAYLAND_DISPLAY), else egl
    (headless, GPU or Mesa's software EGL). "egl", "osmesa" and "glfw" are taken as given.
    """
    if preference not in BACKENDS:
        raise ValueError(f"GL backend {preference!r}: must be one of {', '.join(BACKENDS)}")
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if not chosen:
        if preference == "auto":
            has_screen = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
            chosen = "glfw" if has_screen else "egl"
        else:
            chosen = preference
        if "mujoco" in sys.modules:
            # Too late to matter for this process: mujoco already picked its context.
            warnings.warn(
                f"mujoco was imported before the GL backend was chosen; MUJOCO_GL={chosen} "
                "may not take effect",
                RuntimeWarning,
                stacklevel=2,
            )
        os.environ["MUJOCO_GL"] = chosen
    platform = _PYOPENGL.get(chosen)
    if platform:
        os.environ.setdefault("PYOPENGL_PLATFORM", platform)
    # A failing GLFW context also prints GLFW's own warnings; the twin camera's one-line
    # error already says what went wrong and what to do.
    warnings.filterwarnings("ignore", module=r"glfw(\.|$)")
    return chosen
