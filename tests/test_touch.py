"""The table touched with the tool (`calibrate --touch`): the UR5e driver over the real ur-rtde
client against the UR controller emulator, whose twin's table [sim] table_offset_xyz_m moves."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

from tso_app.cli import main

OFFSET = "--set", "sim.table_offset_xyz_m=[0.0, 0.0, 0.003]"  # the twin's table 3 mm above the nominal one
FEW = "--set", "calibration.touch_points=3"


def _run(argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def calibration_3mm_off(tmp_path_factory) -> Path:
    """A calibration the app accepts whose table is the config's nominal one: 3 mm below the
    twin's true table (made by `calibrate --fake`, its table then set to the nominal pose)."""
    from tso_app.config import load_config

    out = tmp_path_factory.mktemp("cal") / "calibration.json"
    rc, _, err = _run(["calibrate", "--fake", "--poses", "4", "--out", str(out), *OFFSET])
    assert rc == 0, err
    doc = json.loads(out.read_text())
    doc["T_base_table"] = np.asarray(load_config(None).table.T_base_table, dtype=float).tolist()
    out.write_text(json.dumps(doc))
    return out


def test_touch_recovers_a_3_mm_table_offset_set_in_the_twin():
    """Done-when of 3/8: within 0.5 mm. Against the config's nominal table (no calibration
    file), which is 3 mm off the twin's: refused, exit 4."""
    rc, out, err = _run(["calibrate", "--touch", "--fake", "--json", *OFFSET, *FEW])
    assert rc == 4, err  # first: a run that printed no JSON says why
    result = json.loads(out.strip().splitlines()[-1])
    assert abs(result["centre_offset_mm"] - 3.0) <= 0.5, result
    assert all(abs(p["offset_mm"] - 3.0) <= 0.5 for p in result["points"]) and len(result["points"]) == 3
    assert result["tilt_deg"] < 0.1 and not result["agrees"] and result["compared_with"] == "[table]"
    # Gentle: the descent stopped on each reading well under the contact force limit (12 N).
    assert all(p["force_n"] < 12.0 for p in result["points"])
    assert "REFUSED" in err and "+3.0" in err


def test_touch_refuses_a_calibration_3_mm_off_and_leaves_it_as_it_is(calibration_3mm_off):
    before = hashlib.sha256(calibration_3mm_off.read_bytes()).hexdigest()
    rc, out, err = _run(["calibrate", "--touch", "--fake", "--json", "--calibration", str(calibration_3mm_off),
                         *OFFSET, *FEW])
    assert rc == 4, err
    result = json.loads(out.strip().splitlines()[-1])
    assert not result["agrees"] and result["written"] is None, err
    assert abs(result["centre_offset_mm"] - 3.0) <= 0.5
    assert "left as it is" in err
    assert hashlib.sha256(calibration_3mm_off.read_bytes()).hexdigest() == before
    assert sorted(p.name for p in calibration_3mm_off.parent.iterdir() if p.suffix == ".json") == ["calibration.json"]


def test_touch_writes_the_touched_table_into_the_calibration_keeping_a_backup(calibration_3mm_off, tmp_path):
    from tso_app import cell
    from tso_app.config import apply_overrides, load_config

    path = tmp_path / "calibration.json"
    path.write_bytes(calibration_3mm_off.read_bytes())
    rc, out, err = _run(["calibrate", "--touch", "--fake", "--json", "--calibration", str(path), "--write-table",
                         *OFFSET, *FEW])
    assert rc == 0, err
    result = json.loads(out.strip().splitlines()[-1])
    assert result["written"] == str(path) and result["backup"] and Path(result["backup"]).read_bytes() == \
        calibration_3mm_off.read_bytes()
    cfg = apply_overrides(load_config(None), [("sim.table_offset_xyz_m", [0.0, 0.0, 0.003])])
    truth = cell.true_T_base_table(cfg)
    written = cell.calibration_from_file(cfg, path).T_base_table
    assert abs(float(truth[:3, 2] @ (written[:3, 3] - truth[:3, 3]))) < 0.0005  # on the true table
    assert float(written[:3, 2] @ truth[:3, 2]) > np.cos(np.radians(0.1))
    assert json.loads(path.read_text())["touch"]["centre_offset_mm"] == pytest.approx(result["centre_offset_mm"])


@pytest.mark.parametrize("argv, field", [
    (["calibrate", "--touch", "--write-table", "--fake"], "--write-table"),  # no calibration file to write into
    (["calibrate", "--calibration", "x.json"], "--calibration"),  # only for --touch
    (["calibrate", "--write-table"], "--write-table"),
    (["calibrate", "--touch", "--set", "robot.driver=ur5e", "--set", "camera.driver=realsense"], "[calibration] file"),
])
def test_touch_inputs_that_cannot_work_are_exit_2_naming_the_field(argv, field):
    rc, _, err = _run(argv)
    assert rc == 2 and field in err, err


def test_a_touched_plane_moves_the_believed_table_onto_it():
    from tso_app.runtime.touch import TouchResult

    T = np.eye(4)
    T[:3, 3] = (0.5, 0.0, 0.01)
    n = np.array([0.01, 0.0, 1.0]) / np.linalg.norm([0.01, 0.0, 1.0])
    result = TouchResult([], n, float(n @ np.array([0.5, 0.0, 0.013])), 3.0, 0.57, 0.0, 2.0)
    C = result.corrected_table(T)
    assert np.allclose(C[:3, 2], n) and np.allclose(C[:3, 3], (0.5, 0.0, 0.013))
    assert np.allclose(C[:3, :3].T @ C[:3, :3], np.eye(3))


def test_the_driver_refuses_a_touch_faster_than_10_mm_s_or_harder_than_its_limit(tmp_path):
    from hardware.errors import MotionRefused
    from hardware.sim.ur_controller import start_emulator
    from hardware.types import JointTrajectory
    from hardware.ur5e.driver import UR5eRobot
    from tso_app import cell
    from tso_app.config import load_config

    cfg = load_config(None)
    with start_emulator(cell.ur_emulator_settings(cfg)) as emu:
        robot = UR5eRobot(cell.ur5e_settings(cfg, host="127.0.0.1"))
        robot.connect()
        try:
            q0 = robot.joint_positions()
            q1 = q0 + np.radians([0.0, 1.0, 0.0, 0.0, 0.0, 0.0])  # ~1 cm of tool travel
            fast = JointTrajectory(np.array([0.0, 0.5]), np.array([q0, q1]), ["push", "push"])
            with pytest.raises(MotionRefused, match="mm/s"):
                robot.touch(fast, 3.0)
            slow = JointTrajectory(np.array([0.0, 5.0]), np.array([q0, q1]), ["push", "push"])
            for force in (0.0, float("nan"), cfg.safety.push_force_limit):
                with pytest.raises(MotionRefused, match="force"):
                    robot.touch(slow, force)
            assert np.allclose(emu.side.state()["joints"], q0, atol=1e-5)  # nothing moved
        finally:
            robot.disconnect()


def test_a_table_lower_than_the_search_reach_is_no_contact_and_the_arm_comes_back_up():
    """The twin's table 8 mm below the nominal one, the search 5 mm deep: no contact at the first
    point, TouchFailed naming it (exit 4 on the command line), and the arm lifted back above the
    table, not left at the bottom of the descent."""
    from hardware.sim.ur_controller import start_emulator
    from hardware.ur5e.driver import UR5eRobot
    from tso_app import cell
    from tso_app.config import apply_overrides, load_config
    from tso_app.runtime.touch import APPROACH_HEIGHT, SEARCH_MARGIN, TouchFailed, touch_table

    cfg = apply_overrides(load_config(None), [("sim.table_offset_xyz_m", [0.0, 0.0, -0.008])])
    c, r = cfg.calibration, cfg.robot.fingertip_radius
    T = np.asarray(cfg.table.T_base_table, dtype=float)  # believed: the nominal table, 8 mm too high
    T_low = T.copy()
    T_low[2, 3] -= c.touch_search_mm / 1000.0 + SEARCH_MARGIN
    with start_emulator(cell.ur_emulator_settings(cfg)) as emu:
        robot = UR5eRobot(cell.ur5e_settings(cfg, host="127.0.0.1"))
        robot.connect()
        try:
            planner = cell.make_planner(cfg, T).with_kinematics(robot.kinematics)
            touch_planner = cell.make_planner(cfg, T_low).with_kinematics(robot.kinematics)
            with pytest.raises(TouchFailed, match=r"touch point 1 .* no contact down to 5 mm below"):
                touch_table(robot, planner, touch_planner, T, home=cfg.robot.home_joints, points=3, radius=0.12,
                            speed=c.touch_speed_mm_s / 1000.0, force_n=c.touch_force_n,
                            search=c.touch_search_mm / 1000.0, fingertip_radius=r, tolerance_mm=2.0)
            F = np.asarray(emu.side.state()["T_base_flange"], dtype=float)
            tip = F[:3, 3] + cfg.robot.tool_rod_length * F[:3, 2]
            assert tip[2] - T[2, 3] - r > APPROACH_HEIGHT - 0.002  # back up where the descent began
        finally:
            robot.disconnect()
