"""The speed slider and the controller's own safety limits (issue 32, items 3 and 4), through
the real ur-rtde 1.6.5 client against the UR controller emulator. Every timed assertion is in
the controller's time (its cycle log), whatever the host's load does to wall time."""

from __future__ import annotations

import math

import numpy as np
import pytest

import hardware.ur5e.driver as drv
from hardware.errors import MotionRefused, OutsideSafetyLimits, ProtectiveStop
from hardware.sim.ur_controller.script import SERVO_STOP, SERVOJ
from hardware.types import RobotMode
from hardware.ur5e.dh import fk_dh
from test_ur5e_driver import app_cfg, emu, emulator, robot, teleport, when_moved  # noqa: F401 - fixtures
from ur_helpers import CycleLog, descent, smooth_move, wait_for

pytestmark = pytest.mark.ur_emulator

TWENTY_DEG = np.radians([20, 0, 0, 0, 0, 0])


def commands(emu) -> dict:
    return emu.side.state()["commands"]


def stream_log(emu, t0: float) -> CycleLog:
    """The cycle log from t0 once the controller holds still again."""
    wait_for(lambda: emu.side.state()["reference_mode"] == "hold", timeout=20.0)
    return CycleLog.since(emu, t0)


def last_point(log: CycleLog) -> int:
    """The cycle that took the stream's last new servoj point."""
    servo = log.command == SERVOJ
    new = np.concatenate([[False], np.any(np.diff(log.target, axis=0) != 0.0, axis=1)])
    return int(np.nonzero(servo & new)[0][-1])


def arrival(log: CycleLog, q_end: np.ndarray, tol: float = math.radians(0.05)) -> float:
    """Controller time the reference first came within tol of q_end."""
    there = np.nonzero(np.max(np.abs(log.reference - q_end), axis=1) < tol)[0]
    assert len(there), "the reference never reached the end"
    return float(log.time[there[0]])


# --------------------------------------------------------------------------- the slider
def test_the_emulator_slider_slows_the_servo_progress(robot, emu, monkeypatch):
    """At 50 % a 1 s servo stream plays out over at least 2 s of controller time, never faster
    than half its planned speed; at 100 % the reference keeps up with the points as they come.
    (The driver's slider checks are switched off, and its arrival margin stretched, so the
    motion runs to its end at the slowed pace.)"""
    monkeypatch.setattr(drv, "FULL_SPEED_SCALING", 0.0)
    monkeypatch.setattr(drv, "ARRIVAL_MARGIN_S", 5.0)
    peak = math.pi / 2 * math.radians(10) / 1.0  # rad/s: smooth_move's, 10 deg in 1 s
    for slider in (1.0, 0.5):
        emu.side.configure(speed_slider=slider)
        q0 = robot.joint_positions()
        q1 = q0 + (TWENTY_DEG / 2 if slider == 1.0 else -TWENTY_DEG / 2)
        t0 = emu.side.state()["time"]
        robot.execute(smooth_move(q0, q1, 1.0))
        log = stream_log(emu, t0)
        first = int(np.nonzero(log.command == SERVOJ)[0][0])
        last = last_point(log)
        there = arrival(log, q1)
        assert np.all(log.speed_slider[first:] == slider)
        if slider == 1.0:
            assert there - log.time[last] < 0.05  # at 100 % the reference keeps up with the stream
        else:
            speed = np.abs(np.diff(log.reference[first:, 0])) / np.diff(log.time[first:])
            assert np.max(speed) < 0.5 * peak * 1.1, (np.max(speed), peak)
            # Within 0.05 deg of the end 0.955 s into the stream (the half-cosine's tail): at 50 %
            # 1.91 s of controller time, at 100 % it would be about 1 s.
            assert there - log.time[first] >= 1.8, there - log.time[first]


def test_a_slider_below_100_percent_refuses_the_motion(robot, emu):
    emu.side.configure(speed_slider=0.7)
    wait_for(lambda: robot.status().mode == RobotMode.FAULT)
    q0 = robot.joint_positions()
    with pytest.raises(MotionRefused, match="speed slider is at 70 %: set the speed slider on the teach pendant to "
                                            "100 %"):
        robot.execute(smooth_move(q0, q0 + TWENTY_DEG, 1.0))
    assert commands(emu).get("servoj", 0) == 0
    emu.side.configure(speed_slider=1.0)
    wait_for(lambda: robot.status().ok)


def test_a_slider_dropped_mid_motion_stops_the_arm_at_once(robot, emu):
    q0 = robot.joint_positions()
    traj = smooth_move(q0, q0 + TWENTY_DEG, 2.0)
    t0 = emu.side.state()["time"]
    timer, dropped = when_moved(emu, q0, lambda side: side.configure(speed_slider=0.5))
    with pytest.raises(ProtectiveStop, match="speed slider dropped to 50 % at t = .*set the speed slider on the "
                                             "teach pendant to 100 %"):
        robot.execute(traj)
    timer.join()
    assert "time" in dropped, "the arm never moved 3 deg"
    log = stream_log(emu, t0)
    drop = int(np.argmax(log.speed_slider < 1.0))
    stop = log.first(SERVO_STOP)
    # In controller time: the stop came within 0.25 s (a loaded host's stall) of the drop, the
    # stream ended there, far from its 2 s end, and the arm was still short of the 20 deg.
    assert 0.0 < log.time[stop] - log.time[drop] < 0.25, log.time[stop] - log.time[drop]
    servo = np.nonzero(log.command == SERVOJ)[0]
    assert log.time[servo[-1]] - log.time[servo[0]] < 1.8
    assert log.joints[-1][0] - q0[0] < math.radians(17)
    emu.side.configure(speed_slider=1.0)
    robot.unlock_protective_stop(confirm=True)
    wait_for(lambda: robot.status().ok)  # the slider's change comes with the next data package


def test_a_motion_held_back_past_its_end_is_a_fault(robot, emu, monkeypatch):
    """The slider at 30 % with the driver's slider checks switched off: the arm trails the
    stream (by less than the following-error limit: 10 deg in 2 s) and cannot arrive by the
    last point plus the servo lookahead plus ARRIVAL_MARGIN_S."""
    monkeypatch.setattr(drv, "FULL_SPEED_SCALING", 0.0)
    emu.side.configure(speed_slider=0.3)
    q0 = robot.joint_positions()
    q1 = q0 + TWENTY_DEG / 2
    t0 = emu.side.state()["time"]
    with pytest.raises(ProtectiveStop, match="did not reach the end of the motion: .* deg from it on shoulder_pan "
                                             "0.60 s .* after the last point.*held back"):
        robot.execute(smooth_move(q0, q1, 2.0))
    log = stream_log(emu, t0)
    last, stop = last_point(log), log.first(SERVO_STOP)
    # In controller time: stopped no sooner than lookahead + margin after the last point, long
    # before the slowed arm could arrive (at least 0.8 s of the 2 s stream left at 30 %, on a
    # host that streams at half speed), and then still short of the end.
    # (Less 10 ms: the driver counts from the controller time of the data it last read, which
    # trails the cycle that took the last point by a package or two.)
    held = log.time[stop] - log.time[last]
    assert drv.SERVO_LOOKAHEAD_S + drv.ARRIVAL_MARGIN_S - 0.01 <= held < 1.5, held
    assert q1[0] - log.joints[stop][0] > math.radians(1.0), math.degrees(q1[0] - log.joints[stop][0])
    emu.side.configure(speed_slider=1.0)
    robot.unlock_protective_stop(confirm=True)
    wait_for(lambda: robot.status().ok)


# --------------------------------------------------------------------------- the safety limits
def test_a_waypoint_beyond_the_controllers_joint_limits_is_refused_before_moving(robot, emu):
    q0 = robot.joint_positions()
    upper = np.array(emu.settings.safety_joint_max)
    upper[0] = q0[0] + math.radians(10)
    emu.side.configure(safety_joint_max=list(upper))
    traj = smooth_move(q0, q0 + TWENTY_DEG, 2.0)
    assert robot.last_safety_check is None or robot.last_safety_check.waypoints > 0
    with pytest.raises(OutsideSafetyLimits, match=r"waypoint (\d+) at t = .* s \(transfer\) is outside the "
                                                  r"controller's safety limits: its joint limits \(isJoints") as e:
        robot.execute(traj)
    assert "safety planes" not in str(e.value)
    i = int(str(e.value).split("waypoint ")[1].split()[0])
    assert traj.positions[i][0] > upper[0]  # the waypoint named is one beyond the limit
    c = commands(emu)
    assert c.get("servoj", 0) == 0 and c["is_joints_within_safety_limits"] >= 1
    assert np.allclose(robot.joint_positions(), q0, atol=1e-6) and robot.status().ok
    # Within them, the same motion runs; what the checks cost is bounded (each a round trip).
    emu.side.configure(safety_joint_max=list(emu.settings.safety_joint_max))
    emu.side.reset_stats()
    robot.execute(traj)
    from hardware.ur5e.pose import pose_to_matrix

    points = drv.safety_check_indices(traj, drv.SAFETY_CHECK_SPACING_S, pose_to_matrix(robot.settings.tcp_offset))
    assert 5 <= len(points) < len(traj.times) / 4
    assert commands(emu)["is_joints_within_safety_limits"] == commands(emu)["is_pose_within_safety_limits"] == len(points)
    assert robot.last_safety_check.waypoints == len(points) and robot.last_safety_check.of == len(traj.times)


def test_a_waypoint_through_the_safety_plane_is_refused_naming_the_tcp_pose(robot, emu, app_cfg):
    q_above, traj = descent(app_cfg, depth=0.03)
    teleport(emu, robot, q_above)
    T = np.asarray(app_cfg.table.T_base_table)
    n = T[:3, 2]
    emu.side.configure(safety_plane=[*map(float, n), float(n @ T[:3, 3])])  # the table top itself
    with pytest.raises(OutsideSafetyLimits, match=r"waypoint \d+ at t = .* \(descend\) .*its joint limits .* and its "
                                                  r"safety planes for the TCP \(isPoseWithinSafetyLimits, TCP \["):
        robot.execute(traj)
    assert commands(emu).get("servoj", 0) == 0 and robot.status().ok


def test_the_safety_check_points_cover_each_joints_extremes_and_segment_ends():
    from hardware.types import JointTrajectory

    t = np.linspace(0.0, 3.0, 151)
    P = np.zeros((151, 6))
    P[:, 0] = np.sin(t * 2.0)  # extremes at t = 0.785 and 2.356
    segments = ["approach"] * 40 + ["push"] * 70 + ["lift"] * 41
    idx = drv.safety_check_indices(JointTrajectory(t, P, segments), 0.5, np.eye(4))
    assert idx == sorted(set(idx)) and idx[-1] == 150 and 0 in idx
    assert {int(np.argmax(P[:, 0])), int(np.argmin(P[:, 0])), 39, 109} <= set(idx)
    assert len(idx) < 20  # not all 151


def test_the_driver_names_the_tcp_it_asks_about(robot, emu, app_cfg):
    """The pose asked is the flange's (nominal DH) with the push rod's TCP offset."""
    q = robot.joint_positions()
    T = fk_dh(q)
    tip = T[:3, 3] + T[:3, 2] * app_cfg.robot.tool_rod_length
    emu.side.configure(safety_plane=[0.0, 0.0, 1.0, float(tip[2]) + 0.001])
    assert robot.pose_within_safety_limits([*tip, 0, 0, 0]) is False
    emu.side.configure(safety_plane=[0.0, 0.0, 1.0, float(tip[2]) - 0.001])
    assert robot.pose_within_safety_limits([*tip, 0, 0, 0]) is True
    assert robot.joints_within_safety_limits(q) is True
    emu.side.configure(safety_plane=[0.0, 0.0, 1.0, float(tip[2]) + 0.001])
    assert robot.joints_within_safety_limits(q) is False  # the joints' TCP is judged against the plane too


def test_the_emulators_pendant_settings_refuse_bad_values_naming_the_field(app_cfg):  # noqa: F811
    import dataclasses

    from hardware.sim.ur_controller.settings import EmulatorSettings
    from tso_app.cell import ur_emulator_settings
    from tso_app.config import apply_overrides
    from tso_app.errors import BadInput

    s = ur_emulator_settings(app_cfg)
    # The config's plane: the table's up as its normal, 5 cm below the table top.
    T = np.asarray(app_cfg.table.T_base_table)
    assert np.allclose(s.safety_plane[:3], T[:3, 2])
    assert math.isclose(s.safety_plane[3], T[:3, 2] @ T[:3, 3] - 0.05, abs_tol=1e-12)
    assert EmulatorSettings.from_json(s.to_json()) == s
    for field, value in (("speed_slider", 1.5), ("safety_plane", (0.0, 0.0, 2.0, 0.0)),
                         ("safety_joint_min", (7.0,) * 6)):
        with pytest.raises(ValueError, match=f"EmulatorSettings.{field}"):
            dataclasses.replace(s, **{field: value})
    with pytest.raises(BadInput, match="emulator_joint_max_deg"):
        apply_overrides(app_cfg, "sim.emulator_joint_max_deg", [-360.0] * 6)
