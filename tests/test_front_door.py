"""The README's first command on a fresh headless machine: nothing may load MuJoCo before the
CLI has chosen its GL backend (MuJoCo reads MUJOCO_GL once, on import), so `tso-app run --fake`
must work with no MUJOCO_GL, no display and no PYOPENGL_PLATFORM in the environment."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_GL_VARS = ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM")


def _bare_env() -> dict:
    return {k: v for k, v in os.environ.items() if k not in _GL_VARS}


def test_loading_the_config_leaves_mujoco_unimported():
    code = ("import sys; from tso_app.config import load_config; load_config(None); "
            "from tso_app.config import apply_overrides; "
            "print('mujoco' in sys.modules)")
    p = subprocess.run([sys.executable, "-c", code], env=_bare_env(), capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "False", "mujoco was imported while the config was loaded"


def test_the_twin_package_itself_imports_no_mujoco():
    code = "import sys, hardware.sim, hardware.sim.randomize; print('mujoco' in sys.modules)"
    p = subprocess.run([sys.executable, "-c", code], env=_bare_env(), capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "False"


def test_run_fake_works_headless_with_no_gl_variables(tmp_path):
    """What `make run` does for a newcomer, short: the arm-mode twin renders its wrist camera."""
    out = tmp_path / "rec"
    p = subprocess.run([sys.executable, "-m", "tso_app", "run", "--fake", "--dry-run", "--out", str(out)],
                       env=_bare_env(), cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "no OpenGL backend" not in p.stderr
    assert "ep 1 step  1" in p.stdout  # it observed, decided and planned a step
    assert (out / "summary.json").is_file()
