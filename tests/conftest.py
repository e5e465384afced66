"""Shared test setup: a headless GL backend before anything imports mujoco, and config helpers."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = REPO_ROOT / "config.toml"


@pytest.fixture
def cfg():
    """The default config, validated."""
    from tso_app.config import load_config

    return load_config(None)


@pytest.fixture
def config_file(tmp_path):
    """``config_file(old, new)``: a copy of the default config.toml with one text replacement
    (``old`` must occur exactly once), written under tmp_path; returns its path."""

    def make(old: str = "", new: str = "", name: str = "config.toml") -> Path:
        text = DEFAULT_CONFIG.read_text()
        if old:
            assert text.count(old) == 1, f"{old!r} occurs {text.count(old)} times in config.toml"
            text = text.replace(old, new)
        path = tmp_path / name
        path.write_text(text)
        return path

    return make
