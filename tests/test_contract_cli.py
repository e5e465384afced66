"""Rows of the exit-code contract the command line keeps: a broken calibration named in the
config is found in every mode; a real arm never runs on the twin's camera; --set values are
judged together and named; two commands never share an --out folder; a closed stdout and a
full disk still end in a whole record."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tso_app.cli import main

FINGERTIP = ["run", "--fake", "--mode", "fingertip", "--baseline", "heuristic"]


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


# ---- a calibration file where none is used ----------------------------------------------------
def _calibration_files(tmp_path: Path, good: Path) -> dict[str, tuple[Path, str]]:
    doc = json.loads(good.read_text())
    garbage = tmp_path / "garbage.json"
    garbage.write_bytes(b"\x00not json{")
    non_rigid = tmp_path / "non_rigid.json"
    bent = dict(doc, T_base_table=[[2.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    non_rigid.write_text(json.dumps(bent))
    nan = tmp_path / "nan.json"
    nan.write_text(json.dumps(doc).replace(str(doc["T_base_table"][0][3]), "NaN", 1))
    return {"garbage": (garbage, ""), "missing": (tmp_path / "missing.json", ""),
            "non-rigid": (non_rigid, "T_base_table"), "NaN": (nan, "T_base_table")}


@pytest.fixture(scope="module")
def good_calibration(tmp_path_factory):
    out = tmp_path_factory.mktemp("cal") / "calibration.json"
    assert main(["calibrate", "--fake", "--out", str(out), "--poses", "4"]) == 0
    return out


def test_a_broken_calibration_file_in_the_config_is_exit_2_in_fingertip_mode_too(good_calibration, tmp_path, capsys):
    capsys.readouterr()
    for what, (path, field) in _calibration_files(tmp_path, good_calibration).items():
        rc = main(FINGERTIP + ["--dry-run", "--out", str(tmp_path / f"r-{what}"),
                               "--set", f'calibration.file="{path}"'])
        line = _one_line(capsys)
        assert rc == 2 and str(path) in line and field in line, (what, line)
        assert not (tmp_path / f"r-{what}").exists()
    # The good file is read and the run goes on: the check is of the file, not of the mode.
    rc = main(FINGERTIP + ["--dry-run", "--out", str(tmp_path / "r-good"),
                           "--set", f'calibration.file="{good_calibration}"'])
    assert rc == 0, capsys.readouterr().err


def test_calibration_flag_in_fingertip_mode_is_refused_saying_why(good_calibration, tmp_path, capsys):
    capsys.readouterr()
    rc = main(FINGERTIP + ["--dry-run", "--calibration", str(good_calibration), "--out", str(tmp_path / "r")])
    line = _one_line(capsys)
    assert rc == 2 and line.startswith("--calibration: fingertip mode has no camera") and not (tmp_path / "r").exists()


# ---- the real arm and the twin's camera -------------------------------------------------------
def test_the_real_arm_on_the_twins_camera_is_refused(tmp_path, capsys):
    rc = main(["run", "--robot", "ur5e", "--dry-run", "--set", "camera.driver=twin", "--out", str(tmp_path / "r")])
    line = _one_line(capsys)
    assert rc == 2 and line.startswith("--set camera.driver: [camera] driver = twin: the real UR5e needs a real camera")
    rc = main(["calibrate", "--set", "robot.driver=ur5e", "--set", "camera.driver=twin", "--out", str(tmp_path / "c.json")])
    assert rc == 2 and "needs a real camera" in _one_line(capsys)


def test_the_emulated_arm_may_use_the_twins_camera():
    from tso_app.cell import check_real_arm_camera
    from tso_app.config import load_config

    cfg = load_config(None)
    check_real_arm_camera(cfg, "twin", "twin")  # --fake, and --fake --rtde (its robot driver is the twin's)
    check_real_arm_camera(cfg, "ur5e", "realsense")


# ---- --set --------------------------------------------------------------------------------------
@pytest.mark.parametrize("order", [0, 1])
def test_coupled_set_values_are_judged_together_in_either_order(order, tmp_path, capsys):
    # Alone, the new min is above today's max (0.3): only the pair is a valid workspace.
    pair = ["safety.workspace_min=[0.35,-0.3,-0.001]", "safety.workspace_max=[0.6,0.3,0.8]"]
    sets = [a for s in (pair if order == 0 else pair[::-1]) for a in ("--set", s)]
    from tso_app.config import apply_overrides, load_config, parse_override

    cfg = apply_overrides(load_config(None), [parse_override(s) for s in sets[1::2]])
    assert cfg.safety.workspace_min[0] == 0.35 and cfg.safety.workspace_max[0] == 0.6
    bad = ["safety.workspace_min=[0.35,-0.3,-0.001]", "safety.workspace_max=[0.3,0.3,0.8]"]
    sets = [a for s in (bad if order == 0 else bad[::-1]) for a in ("--set", s)]
    assert main(FINGERTIP + ["--dry-run", *sets, "--out", str(tmp_path / "r")]) == 2
    line = _one_line(capsys)
    assert line.startswith("--set safety.workspace_max: [safety] workspace_max = [0.3, 0.3, 0.8]: must be >"), line


def test_a_refused_set_value_names_set_and_its_key_not_the_config_file(tmp_path, capsys):
    # Valid for the schema, refused by the scene generator: the line blames the --set.
    argv = ["run", "--fake", "--dry-run", "--baseline", "heuristic"]
    rc = main(argv + ["--set", "features.min_target_pixels=5000", "--out", str(tmp_path / "r")])
    line = _one_line(capsys)
    assert rc == 2 and line.startswith("--set features.min_target_pixels: [features] min_target_pixels = 5000: no env1 "
                                       "scene can be drawn"), line
    # The same value from a config file names the file.
    cfg_file = tmp_path / "c.toml"
    text = (Path(__file__).resolve().parents[1] / "config.toml").read_text()
    import re

    cfg_file.write_text(re.sub(r"(?m)^min_target_pixels = \d+", "min_target_pixels = 5000", text, count=1))
    rc = main(argv + ["--config", str(cfg_file), "--out", str(tmp_path / "r2")])
    assert rc == 2 and _one_line(capsys).startswith(f"{cfg_file.resolve()}: [features] min_target_pixels = 5000")


# ---- lists that name nothing --------------------------------------------------------------------
@pytest.mark.parametrize("argv, flag", [(["table", "--rows", ""], "--rows"), (["table", "--rows", " , "], "--rows"),
                                        (["sweep", "--factors", "", "--out", "{tmp}/s"], "--factors")])
def test_an_empty_list_is_refused_not_taken_for_all(argv, flag, tmp_path, capsys):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    t0 = time.process_time()
    assert main(argv) == 2
    assert _one_line(capsys).startswith(flag) and time.process_time() - t0 < 30  # refused, not run
    assert not (tmp_path / "s").exists()


# ---- one --out folder, one command --------------------------------------------------------------
def _tso(*argv: str, **kw) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONFAULTHANDLER"}
    return subprocess.Popen([sys.executable, "-m", "tso_app", *argv], env=env, text=True, **kw)


def test_a_second_eval_into_the_same_folder_is_refused_while_the_first_runs(tmp_path):
    out = tmp_path / "e"
    out.mkdir()  # new and empty: both would once take it, and interleave their episodes.jsonl
    first = _tso("eval", "--mode", "fingertip", "--baseline", "heuristic", "--episodes", "3", "--workers", "1",
                 "--out", str(out), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not (out / ".tso-app-out").exists():
            assert first.poll() is None and time.monotonic() < deadline, first.communicate()
            time.sleep(0.05)
        second = subprocess.run([sys.executable, "-m", "tso_app", "eval", "--mode", "fingertip", "--baseline",
                                 "heuristic", "--episodes", "3", "--workers", "1", "--out", str(out)],
                                capture_output=True, text=True, timeout=120)
        assert second.returncode == 2 and len(second.stderr.strip().splitlines()) == 1, second.stderr
        assert "not empty" in second.stderr and str(out) in second.stderr
    finally:
        _, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    lines = (out / "episodes.jsonl").read_text().splitlines()
    assert [json.loads(x)["episode"] for x in lines] == [0, 1, 2]  # one run's episodes, once each


def test_claiming_a_folder_is_exclusive(tmp_path):
    from tso_app.errors import BadInput
    from tso_app.runtime.record import claim_out_dir

    out = tmp_path / "o"
    out.mkdir()
    claim_out_dir(out)
    with pytest.raises(BadInput, match="not empty"):
        claim_out_dir(out)


# ---- stdout closed early --------------------------------------------------------------------------
def test_a_run_whose_stdout_is_closed_goes_on_and_leaves_a_whole_record(tmp_path):
    out = tmp_path / "r"
    p = _tso(*FINGERTIP, "--episodes", "3", "--out", str(out), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    first = p.stdout.readline()
    p.stdout.close()  # as `| head -1` does
    err = p.stderr.read()
    rc = p.wait(timeout=300)
    assert first.startswith("tso-app run: 3 episode(s)")
    assert rc == 0 and "Traceback" not in err and "BrokenPipe" not in err, err
    assert "standard output was closed" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "done" and summary["exit_code"] == 0 and summary["episodes"] == 3


# ---- a full disk -----------------------------------------------------------------------------------
def test_a_full_disk_stops_the_run_with_its_summary_written(tmp_path):
    """A real full disk: a 6 MiB tmpfs in a mount namespace of the test's own (as root, or as a
    user through a user namespace); the arm run's images fill it within the first episodes."""
    disk = tmp_path / "disk"
    disk.mkdir()
    out = disk / "r"
    unshare = ["unshare", "--mount"] + ([] if os.geteuid() == 0 else ["--map-root-user"])
    script = (f"mount -t tmpfs -o size=6m tso-app-full {disk} && {sys.executable} -m tso_app run --fake "
              f"--baseline heuristic --episodes 20 --out {out} && echo; "
              f"cat {out}/summary.json > {tmp_path}/summary.json; ls -a {out} > {tmp_path}/listing")
    done = subprocess.run(unshare + ["sh", "-c", script], capture_output=True, text=True,
                          timeout=600)
    err = done.stderr
    assert done.returncode == 0, err  # the shell's: the listing was taken
    assert "Traceback" not in err and "No space left on device" in err, err
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "fault" and summary["exit_code"] == 3, summary
    assert "No space left" in summary["fault"]
    assert ".summary-reserve" not in (tmp_path / "listing").read_text()
