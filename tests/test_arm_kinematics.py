"""The arm's own kinematics: a calibrated arm in the emulator, the fit the driver makes of it at
connect, and where the fingertip really goes (the twin's ground truth) with and without it."""

from __future__ import annotations

import dataclasses
import json
import math
import re

import numpy as np
import pytest

from hardware.ur5e.dh import UR5E_DH, DHDeltas, calibrated_table, fk_dh
from hardware.ur5e.pose import matrix_to_pose, pose_to_matrix

HOST = "127.0.0.1"
# An arm calibration that moves the push rod's tip by 5.5 mm at the observation pose (home):
# UR's four terms on every joint, within what factory calibrations do (a few mm, tenths of a degree).
DELTAS = DHDeltas(a=(0.0, 0.003, -0.0015, 0.0, 0.0, 0.0), d=(0.001, 0.0, 0.0, 0.0015, -0.001, 0.0005),
                  alpha=tuple(math.radians(v) for v in (0.05, 0.03, -0.04, 0.02, 0.05, 0.0)),
                  theta=tuple(math.radians(v) for v in (0.5, -0.3, 0.3, 0.25, -0.2, 0.1)))
TABLE_POINT = (0.10, -0.10)  # table frame, m: where the fingertip is sent
CLEARANCE = 0.010  # m: the fingertip's lowest point this far above the table top (clear of it with either model)


def _tip(T_base_flange: np.ndarray, rod: float) -> np.ndarray:
    return T_base_flange[:3, 3] + rod * T_base_flange[:3, 2]


@pytest.fixture(scope="module")
def cfg():
    from tso_app.config import load_config

    return load_config(None)


def _emulator(cfg, deltas: DHDeltas, **extra):
    from hardware.sim.ur_controller import start_emulator
    from tso_app.cell import ur_emulator_settings

    return start_emulator(ur_emulator_settings(cfg, dh_delta_a=deltas.a, dh_delta_d=deltas.d,
                                               dh_delta_alpha=deltas.alpha, dh_delta_theta=deltas.theta, **extra))


def _robot(cfg, tmp_path, cls=None, **changes):
    from hardware.ur5e.driver import UR5eRobot
    from tso_app.cell import ur5e_settings

    settings = dataclasses.replace(ur5e_settings(cfg, host=HOST), kinematics_dir=tmp_path / "kinematics", **changes)
    return (cls or UR5eRobot)(settings)


class _NominalOnly:
    """The fit and the refusal switched off: the driver keeps the nominal DH table."""

    def _check_kinematics(self):
        self._kinematics = None
        self._kinematics_problem = None
        self.kinematics_report = None


def _send_to_table_point(cfg, robot, emu) -> np.ndarray:
    """Plan (with the driver's kinematics) and run a move that puts the fingertip CLEARANCE above
    TABLE_POINT; return where the twin's fingertip really is, base frame (ground truth)."""
    from tso_app import cell

    planner = cell.make_planner(cfg).with_kinematics(robot.kinematics)
    rod, r = cfg.robot.tool_rod_length, cfg.robot.fingertip_radius
    q_home = robot.joint_positions()
    T_target = planner.arm.fingertip_pose(q_home)
    T_bt = cfg.table.T_base_table
    T_target[:3, 3] = T_bt[:3, :3] @ np.array([*TABLE_POINT, r + CLEARANCE]) + T_bt[:3, 3]
    ik = planner.ik.solve(T_target, q_home, position_tolerance=1e-5, orientation_tolerance_deg=0.01)
    assert ik.ok, ik
    from hardware.types import Segment

    plan = planner.plan_joint_move(q_home, ik.q, Segment.DESCEND)  # a contact segment may come near the table
    assert plan.ok, plan.reason
    robot.execute(plan.trajectory)
    return _tip(np.asarray(emu.side.state()["T_base_flange"], dtype=float), rod)


def test_the_deltas_move_the_tool_by_5_mm_at_the_observation_pose(cfg):
    T_tcp = pose_to_matrix([0.0, 0.0, cfg.robot.tool_rod_length, 0.0, 0.0, 0.0])
    q = cfg.robot.home_joints
    moved = np.linalg.norm((fk_dh(q, calibrated_table(DELTAS)) @ T_tcp)[:3, 3] - (fk_dh(q) @ T_tcp)[:3, 3])
    assert moved >= 0.005, moved


def test_the_fingertip_goes_where_it_is_planned_on_a_calibrated_arm_and_not_without_the_fit(cfg, tmp_path):
    """Done-when of 3/8: with the fit, the fingertip at rest on a planned table point is within
    0.5 mm of where the nominal arm puts it; with the fit and its refusal switched off, 4 mm or
    more away. All through the real ur-rtde client against the emulator's calibrated twin."""
    with _emulator(cfg, DHDeltas()) as emu:
        robot = _robot(cfg, tmp_path)
        robot.connect()
        try:
            assert robot.kinematics_report["nominal_check_mm"] < 1e-6  # a nominal arm is its own fit
            tip_nominal_arm = _send_to_table_point(cfg, robot, emu)
        finally:
            robot.disconnect()
    T_bt = cfg.table.T_base_table
    planned = T_bt[:3, :3] @ np.array([*TABLE_POINT, cfg.robot.fingertip_radius + CLEARANCE]) + T_bt[:3, 3]
    assert np.linalg.norm(tip_nominal_arm - planned) < 0.0005

    with _emulator(cfg, DELTAS) as emu:
        robot = _robot(cfg, tmp_path)
        robot.connect()
        try:
            report = robot.kinematics_report
            assert report["nominal_at_connect_mm"] >= 5.0 and report["fitted_at_connect_mm"] < 0.05, report
            assert report["fitted_check_mm"] < 0.05 and not report["refused"]
            tip_fitted = _send_to_table_point(cfg, robot, emu)
        finally:
            robot.disconnect()
        emu.side.set_joints(cfg.robot.home_joints)  # back at the observation pose for the next driver
        off = _robot(cfg, tmp_path, type("NominalUR5e", (_NominalOnly, _robot_class()), {}))
        off.connect()
        try:
            assert off.kinematics == UR5E_DH
            tip_nominal_model = _send_to_table_point(cfg, off, emu)
        finally:
            off.disconnect()
    print(f"fingertip vs the nominal arm's: fitted {np.linalg.norm(tip_fitted - tip_nominal_arm) * 1000:.3f} mm, "
          f"nominal model {np.linalg.norm(tip_nominal_model - tip_nominal_arm) * 1000:.3f} mm")
    assert np.linalg.norm(tip_fitted - tip_nominal_arm) <= 0.0005, (tip_fitted - tip_nominal_arm) * 1000
    assert np.linalg.norm(tip_nominal_model - tip_nominal_arm) >= 0.004, (tip_nominal_model - tip_nominal_arm) * 1000


def _robot_class():
    from hardware.ur5e.driver import UR5eRobot

    return UR5eRobot


def test_a_fit_that_disagrees_with_the_controller_refuses_every_motion(cfg, tmp_path):
    """A controller whose forward kinematics no factory calibration explains (5 deg off on the
    shoulder): the fit is refused, the connect line says so, and nothing moves."""
    from hardware.errors import MotionRefused
    from hardware.types import RobotMode

    far = DHDeltas(theta=(0.0, math.radians(5.0), 0.0, 0.0, 0.0, 0.0))
    with _emulator(cfg, far) as emu:
        robot = _robot(cfg, tmp_path)
        robot.connect()
        try:
            report = robot.kinematics_report
            assert report["refused"] and report["fitted_check_mm"] > 0.5
            assert "it will not move" in robot.connect_checks
            status = robot.status()
            assert status.mode == RobotMode.FAULT and "kinematics model disagrees" in status.message
            q = robot.joint_positions()
            from tso_app import cell

            plan = cell.make_planner(cfg).plan_joint_move(q, q + np.radians([2.0, 0, 0, 0, 0, 0]))
            with pytest.raises(MotionRefused, match="kinematics model disagrees"):
                robot.execute(plan.trajectory)
            assert np.allclose(emu.side.state()["joints"], q, atol=1e-4)
            assert not (tmp_path / "kinematics").exists() or not list((tmp_path / "kinematics").iterdir())
        finally:
            robot.disconnect()


def test_the_fit_is_stored_with_the_serial_and_reused_while_it_agrees(cfg, tmp_path):
    with _emulator(cfg, DELTAS) as emu:
        for expect in ("fitted now, saved to", "the stored fit of serial"):
            robot = _robot(cfg, tmp_path)
            robot.connect()
            try:
                assert robot.kinematics_report["source"].startswith(expect), robot.kinematics_report["source"]
                assert robot.kinematics_report["fitted_check_mm"] < 0.05
            finally:
                robot.disconnect()
        serial = emu.settings.serial_number
    stored = json.loads((tmp_path / "kinematics" / f"ur5e-{serial}.json").read_text())
    assert stored["serial"] == serial and stored["check_error_mm"] < 0.05
    # The arm recalibrated (other deltas, the same serial): the stored fit no longer agrees, so it
    # is fitted again, and the old file is kept beside the new one.
    other = DHDeltas(a=(0.0, -0.002, 0.001, 0.0, 0.0, 0.0))
    with _emulator(cfg, other):
        robot = _robot(cfg, tmp_path)
        robot.connect()
        try:
            assert robot.kinematics_report["source"].startswith("fitted now, saved to")
            assert "previous one kept as" in robot.kinematics_report["source"]
        finally:
            robot.disconnect()
    files = sorted(p.name for p in (tmp_path / "kinematics").iterdir())
    assert len(files) == 2 and any(f.endswith(".bak") for f in files)


# --------------------------------------------------------------------------- no emulator

def test_a_calibrated_model_moves_as_its_dh_table_says():
    import mujoco

    from hardware.ur5e.model import ArmSpec, standalone_arm_xml

    table = calibrated_table(DELTAS)
    model = mujoco.MjModel.from_xml_string(standalone_arm_xml(ArmSpec(dh=table)))
    data = mujoco.MjData(model)
    site = model.site("flange").id
    for q in np.random.default_rng(0).uniform(-3.0, 3.0, size=(5, 6)):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        T = fk_dh(q, table)
        assert np.allclose(data.site_xpos[site], T[:3, 3], atol=1e-8)
        assert np.allclose(data.site_xmat[site].reshape(3, 3), T[:3, :3], atol=1e-8)
    assert not np.allclose(fk_dh(np.zeros(6), table), fk_dh(np.zeros(6)), atol=1e-3)


def test_the_fit_reproduces_a_controller_it_was_not_asked_at():
    from hardware.ur5e.kinematics import fit_kinematics

    rng = np.random.default_rng(4)
    tcp = [0.0, 0.0, 0.15, 0.0, 0.0, 0.0]
    for _ in range(3):
        true = calibrated_table(DHDeltas.from_vector(rng.normal(0.0, 0.002, 24)))
        fit = fit_kinematics(lambda q, t: matrix_to_pose(fk_dh(q, true) @ pose_to_matrix(t)), "x", tcp)
        assert fit.check_error_mm < 1e-6 and fit.check_error_deg < 1e-4
        assert fit.nominal_error_mm > 1.0


def test_a_stored_fit_that_is_damaged_or_implausible_is_not_used(tmp_path):
    from hardware.ur5e.kinematics import KinematicsFit, load_fit, save_fit

    fit = KinematicsFit("S1", DELTAS, 0.0, 0.0, 0.0, 5.0, (0.0, 0.0, 0.15, 0.0, 0.0, 0.0))
    path, backup = save_fit(tmp_path, fit)
    assert backup is None and load_fit(tmp_path, "S1") == fit and load_fit(tmp_path, "S2") is None
    data = json.loads(path.read_text())
    data["deltas"]["a_m"][1] = float("nan")
    path.write_text(json.dumps(data))
    assert load_fit(tmp_path, "S1") is None
    data["deltas"]["a_m"][1] = 0.5  # half a metre: no calibration does that
    path.write_text(json.dumps(data))
    assert load_fit(tmp_path, "S1") is None
    path.write_text("{not json")
    assert load_fit(tmp_path, "S1") is None


def test_the_twin_driver_refuses_an_arm_calibration(config_file):
    """The twin driver has no controller to fit: deltas need the emulator (--rtde)."""
    from tso_app.config import load_config
    from tso_app.errors import BadInput
    from tso_app.cell.session import build_session

    path = config_file("dh_delta_d_m = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]", "dh_delta_d_m = [0.002, 0.0, 0.0, 0.0, 0.0, 0.0]")
    with pytest.raises(BadInput, match=r"dh_delta_\*.*--rtde"):
        build_session(load_config(path), fake=True, mode="arm")


def test_deltas_beyond_a_calibration_are_refused_by_the_config(config_file):
    from tso_app.config import load_config
    from tso_app.errors import BadInput

    path = config_file("dh_delta_theta_deg = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
                       "dh_delta_theta_deg = [0.0, 4.0, 0.0, 0.0, 0.0, 0.0]")
    with pytest.raises(BadInput, match="dh_delta_theta_deg"):
        load_config(path)
    path = config_file("kinematics_tolerance_mm = 0.5", "kinematics_tolerance_mm = nan")
    with pytest.raises(BadInput, match="kinematics_tolerance_mm"):
        load_config(path)


def test_the_connect_line_and_the_record_of_run_fake_rtde_give_the_error_before_and_after_the_fit(tmp_path, capsys):
    from tso_app.cli import main

    deltas = [f"sim.dh_delta_a_m={list(DELTAS.a)}", f"sim.dh_delta_d_m={list(DELTAS.d)}",
              f"sim.dh_delta_alpha_deg={[round(math.degrees(v), 6) for v in DELTAS.alpha]}",
              f"sim.dh_delta_theta_deg={[round(math.degrees(v), 6) for v in DELTAS.theta]}"]
    argv = ["run", "--fake", "--rtde", "--dry-run", "--episodes", "1", "--set", "episode.max_steps=1",
            "--out", str(tmp_path / "run")]
    for d in deltas:
        argv += ["--set", d]
    assert main(argv) == 0
    out = capsys.readouterr().out
    line = next(t for t in out.splitlines() if "robot checked at connect" in t)
    nominal, fitted = (float(v) for v in
                       re.search(r"kinematics ([0-9.]+) mm / [0-9.]+ deg off the controller's TCP pose "
                                               r"with the nominal model, ([0-9.]+) mm", line).groups())
    assert nominal >= 5.0 and fitted <= 0.05, line
    record = json.loads((tmp_path / "run" / "summary.json").read_text())["robot_kinematics"]
    assert record["nominal_at_connect_mm"] == pytest.approx(nominal, abs=0.01) and not record["refused"]
    assert record["fitted_check_mm"] < 0.05
