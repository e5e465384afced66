"""Shared test setup: a headless GL backend before anything imports mujoco, config helpers, and
copies of the shipped bundle with other agent options."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

import tempfile  # noqa: E402

# The app stores what it fits of a robot's kinematics in the user's data folder; the suite's
# emulated arms (one serial, many calibrations) get a folder of their own, never the user's.
os.environ["XDG_DATA_HOME"] = tempfile.mkdtemp(prefix="tso-tests-data-")

import signal  # noqa: E402

# A suite started in the background (`make test &`, nohup) inherits Ctrl-C ignored, and so would
# every command the tests start, which then never see the Ctrl-C the signal tests send as a
# terminal would. Python's own handler here means the children start with the default again.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
if signal.getsignal(signal.SIGHUP) is signal.SIG_IGN:  # nohup: the suite itself still outlives the terminal
    signal.signal(signal.SIGHUP, lambda signum, frame: None)

import json  # noqa: E402
import shutil  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = REPO_ROOT / "config.toml"


def tso_env1_with_options(tmp_path, name, **options):
    """A copy of the shipped tso-env1 in tmp_path/name with its agent options changed (None
    deletes one); the networks are the shipped ones."""
    folder = tmp_path / name
    shutil.copytree(REPO_ROOT / "policies/exported/tso-env1", folder)
    m = json.loads((folder / "manifest.json").read_text())
    for k, v in options.items():
        if v is None:
            m["agent_options"].pop(k, None)
        else:
            m["agent_options"][k] = v
    (folder / "manifest.json").write_text(json.dumps(m))
    return folder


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


@pytest.fixture
def read_only_dir(tmp_path):
    """A folder no one may write in, root included: a read-only tmpfs mounted there when the
    tests run as root (permissions bind root in nothing), a folder without write permission
    otherwise. The mount is undone at the end."""
    import subprocess

    ro = tmp_path / "read-only"
    ro.mkdir()
    if os.geteuid() != 0:
        ro.chmod(0o555)
        yield ro
        ro.chmod(0o755)
        return
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tso-app-test-ro", str(ro)],
                          capture_output=True, text=True)
    assert done.returncode == 0, f"as root, a read-only folder is a read-only mount, and mount failed: {done.stderr}"
    try:
        yield ro
    finally:
        subprocess.run(["umount", str(ro)], check=True)
