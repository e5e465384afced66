from __future__ import annotations

import json
import os
import sys
import types
import warnings

import pytest

from hardware.errors import CameraTimeout, DriverUnavailable
from tso_app import cli, glsetup
from tso_app.config import AppConfig

# The least each command needs on its command line to parse.
MINIMAL_ARGS = {"train": ["ae"], "replay": ["recording.db3"], "sweep": ["--out", "x"]}


def test_help_lists_every_command(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in ["run", "calibrate", "check", "eval", "train", "bench", "sim"]:
        assert f"\n    {name}" in out, name


def test_every_command_module_builds_its_parser():
    parser = cli.build_parser()  # imports every command module
    for name in cli.COMMANDS:
        args = parser.parse_args([name, *MINIMAL_ARGS.get(name, []), "--config", "x.toml"])
        assert args.command == name and args.config == "x.toml"


@pytest.mark.parametrize("name", list(cli.COMMANDS))
def test_every_command_takes_config(name, tmp_path, capsys):
    missing = tmp_path / "missing.toml"
    assert cli.main([name, *MINIMAL_ARGS.get(name, []), "--config", str(missing)]) == 2
    assert capsys.readouterr().err == f"{missing}: config file not found\n"


@pytest.mark.parametrize("argv, names", [
    (["nope"], "'nope'"),
    ([], "COMMAND"),
    (["--bogus-flag"], "--bogus-flag"),
    (["run", "--bogus-flag"], "--bogus-flag"),
    (["run", "--episodes", "notanumber"], "--episodes"),
    (["train"], "stage"),
    (["calibrate", "--poses", "0"], "--poses"),
    (["eval", "--episodes", "-3"], "--episodes"),
])
def test_a_usage_error_is_one_line_naming_the_flag_and_one_hint(argv, names, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.splitlines()
    command = next((a for a in argv if not a.startswith("-")), None)
    prog = f"tso-app {command}" if command in cli.COMMANDS else "tso-app"
    assert len(err) == 2 and err[0].startswith(f"{prog}: ") and names in err[0], err
    assert err[1] == f"see: {prog} --help" and "usage:" not in "\n".join(err)


def test_bad_override_exits_2(capsys):
    assert cli.main(["check", "--set", "episode.max_steps=0"]) == 2
    assert capsys.readouterr().err == "--set episode.max_steps: [episode] max_steps = 0: must be >= 1\n"


def test_hardware_fault_exits_3_with_one_line(monkeypatch, capsys):
    from tso_app.commands import check

    def boom(args, cfg):
        raise CameraTimeout("no frame from the D415 within 2.0 s\n(check the USB cable)")

    monkeypatch.setattr(check, "run", boom)
    assert cli.main(["check"]) == 3
    err = capsys.readouterr().err
    assert err.splitlines() == [
        "tso-app check: hardware fault: CameraTimeout: no frame from the D415 within 2.0 s (check the USB cable)"
    ]


def test_driver_unavailable_is_bad_input(monkeypatch, capsys):
    from tso_app.commands import check

    def boom(args, cfg):
        raise DriverUnavailable("driver 'ur5e' is not built yet; use the twin")

    monkeypatch.setattr(check, "run", boom)
    assert cli.main(["check"]) == 2
    assert capsys.readouterr().err == "tso-app check: driver 'ur5e' is not built yet; use the twin\n"


def test_internal_error_exits_1_with_traceback(monkeypatch, capsys):
    from tso_app.commands import check

    def boom(args, cfg):
        e = ZeroDivisionError("bug")
        e.run_dir = "runs/2026-01-01-000000"
        raise e

    monkeypatch.setattr(check, "run", boom)
    assert cli.main(["check"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "ZeroDivisionError: bug" in err
    assert err.splitlines()[-1] == "tso-app check: internal error; run record: runs/2026-01-01-000000"


# ----------------------------------------------------------------------------- sim


def test_sim_exports_a_scene(tmp_path, capsys):
    out = tmp_path / "scenes" / "a"
    assert cli.main(["sim", "--env", "env2", "--seed", "7", "--mode", "fingertip", "--out", str(out)]) == 0
    assert str(out / "scene.json") in capsys.readouterr().out
    scene = json.loads((out / "scene.json").read_text())
    assert scene["env"] == "env2" and scene["seed"] == 7
    assert sum(o["is_target"] for o in scene["objects"]) == 1
    assert all(len(o["half_size"]) == 3 and len(o["position"]) == 3 for o in scene["objects"])
    for name in ("rgb.png", "depth.png", "depth.npy", "cell.png"):
        assert (out / name).stat().st_size > 0


def test_sim_env_defaults_to_the_config(tmp_path):
    out = tmp_path / "o"
    assert cli.main(["sim", "--set", "episode.env=\"env3\"", "--mode", "fingertip", "--out", str(out)]) == 0
    scene = json.loads((out / "scene.json").read_text())
    assert scene["env"] == "env3" and scene["seed"] == 0 and scene["walls"]


def test_sim_never_overwrites_a_scene(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "scene.json").write_text("{}")
    assert cli.main(["sim", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "not empty" in err and str(out) in err
    assert (out / "scene.json").read_text() == "{}" and sorted(p.name for p in out.iterdir()) == ["scene.json"]


@pytest.mark.parametrize("bad, option", [(["--env", "env9"], "--env"), (["--seed", "-1"], "--seed"),
                                         (["--seed", "x"], "--seed")])
def test_sim_rejects_bad_arguments(bad, option, tmp_path, capsys):
    """Exit 2, an error naming the option, and the --out folder it was given never made."""
    out = tmp_path / "out"
    assert cli.main(["sim", *bad, "--out", str(out)]) == 2
    assert option in capsys.readouterr().err
    assert not out.exists()


# ----------------------------------------------------------------------------- GL backend


@pytest.fixture
def clean_gl_env(monkeypatch):
    for var in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.delitem(sys.modules, "mujoco", raising=False)
    return monkeypatch


def test_gl_auto_is_egl_without_a_screen(clean_gl_env):
    assert glsetup.choose_gl_backend("auto") == "egl"
    assert os.environ["MUJOCO_GL"] == "egl" and os.environ["PYOPENGL_PLATFORM"] == "egl"


def test_gl_auto_is_glfw_with_a_screen(clean_gl_env):
    clean_gl_env.setenv("DISPLAY", ":0")
    assert glsetup.choose_gl_backend() == "glfw"
    assert "PYOPENGL_PLATFORM" not in os.environ


def test_gl_explicit_choice_and_environment_wins(clean_gl_env):
    assert glsetup.choose_gl_backend("osmesa") == "osmesa"
    assert os.environ["PYOPENGL_PLATFORM"] == "osmesa"
    assert glsetup.choose_gl_backend("egl") == "osmesa"  # already set: kept
    with pytest.raises(ValueError, match="must be one of"):
        glsetup.choose_gl_backend("vulkan")


def test_gl_warns_when_mujoco_came_first(clean_gl_env):
    clean_gl_env.setitem(sys.modules, "mujoco", types.ModuleType("mujoco"))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        glsetup.choose_gl_backend("egl")
    assert any("imported before" in str(w.message) for w in caught)


def test_no_gl_backend_is_one_clear_line(tmp_path):
    """A GL backend that cannot start (glfw without a screen) ends with one line saying what
    to set, exit 3, and no traceback."""
    import subprocess

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM")}
    env["MUJOCO_GL"] = "glfw"
    p = subprocess.run([sys.executable, "-m", "tso_app", "sim", "--mode", "fingertip", "--out", str(tmp_path / "o")],
                       env=env, capture_output=True, text=True, timeout=120)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 3, p.stderr
    assert len(lines) == 1 and "no OpenGL backend could start" in lines[0] and "MUJOCO_GL=egl" in lines[0]


def test_fine_tune_needs_the_high_level_stage_and_a_bundle(tmp_path, capsys):
    assert cli.main(["train", "high-level", "--fine-tune", "--out", str(tmp_path / "w")]) == 2
    assert "--fine-tune" in capsys.readouterr().err
    assert cli.main(["train", "push-target", "--fine-tune", "--out", str(tmp_path / "w2")]) == 2
    assert "--fine-tune" in capsys.readouterr().err
