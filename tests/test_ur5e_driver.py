"""The UR5e driver through the real ur-rtde 1.6.5 client, against the UR controller emulator
backed by the twin (one emulator process for the module; the ports are fixed, so these run
serially)."""

from __future__ import annotations

import dataclasses
import math
import socket
import threading
import time
from importlib import metadata

import numpy as np
import pytest

from hardware.errors import EmergencyStop, HardwareFault, MotionRefused, ProtectiveStop, RobotDisconnected
from hardware.types import RobotMode
from hardware.ur5e.codes import SafetyMode
from hardware.ur5e.dh import fk_dh
from hardware.ur5e.settings import MAX_CONTACT_FORCE_LIMIT, UR5eSettings, push_rod_tcp
from hardware.sim.ur_controller.script import SERVOJ
from ur_helpers import CycleLog, listening, clock_slack, descent, fingertip, smooth_move, stream_taken, wait_for

pytestmark = pytest.mark.ur_emulator

HOST = "127.0.0.1"


# --------------------------------------------------------------------------- fixtures

@pytest.fixture(scope="module")
def app_cfg():
    from tso_app.config import load_config

    return load_config(None)


@pytest.fixture(scope="module")
def emulator(app_cfg):
    from hardware.sim.ur_controller import start_emulator
    from tso_app.cell import ur_emulator_settings

    # A short unlock delay (a real controller waits 5 s) keeps the tests quick.
    with start_emulator(ur_emulator_settings(app_cfg, unlock_delay_s=0.3)) as emu:
        yield emu


@pytest.fixture
def emu(emulator, app_cfg):
    """The emulator reset: no faults, the default table, the arm at home."""
    from hardware.sim.ur_controller.arm import default_scene

    for fault in ("protective_stop", "emergency_stop", "reduced_mode", "enabling_stop", "remote_off", "drop", "silent"):
        emulator.side.clear(fault)
    if emulator.side.state()["reference_mode"] != "hold":
        # A test that ended mid-motion (a dropped link: the controller holds its last servo
        # target) left the reference running: a protective stop halts it for the next one.
        emulator.side.inject("protective_stop")
        emulator.side.clear("protective_stop")
    s = emulator.settings
    emulator.side.configure(force_limit=s.force_limit, unlock_delay_s=s.unlock_delay_s, tcp_offset=list(s.tcp_offset),
                            payload_mass=s.payload_mass, payload_cog=list(s.payload_cog), robot_model=s.robot_model,
                            controller_version=list(s.controller_version), speed_slider=s.speed_slider,
                            safety_joint_min=list(s.safety_joint_min), safety_joint_max=list(s.safety_joint_max),
                            safety_plane=None if s.safety_plane is None else list(s.safety_plane))
    emulator.side.load_scene(default_scene(), joints=app_cfg.robot.home_joints)
    emulator.side.reset_stats()
    return emulator


def settings(app_cfg, **changes) -> UR5eSettings:
    from tso_app.cell import ur5e_settings

    changes.setdefault("host", HOST)
    return dataclasses.replace(ur5e_settings(app_cfg), **changes)


@pytest.fixture
def robot(emu, app_cfg):
    from hardware.ur5e.driver import UR5eRobot

    r = UR5eRobot(settings(app_cfg))
    r.connect()
    yield r
    r.disconnect()


# --------------------------------------------------------------------------- helpers

def when_moved(emu, q0, action, angle_deg: float = 3.0) -> tuple[threading.Thread, dict]:
    """Run ``action(side)`` on a thread once the twin arm's first joint is ``angle_deg`` past
    q0 (mid-motion, whatever the machine's pace; the thread gives up after 10 s), with a side
    channel connection of its own. The dict gets "time": the controller time read just after
    action returned."""
    done: dict = {}

    def watch():
        from hardware.sim.ur_controller import SideChannel

        side = SideChannel(emu.host, emu.settings.ports.side)  # a connection of its own
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            if abs(side.state()["joints"][0] - q0[0]) > math.radians(angle_deg):
                action(side)
                done["time"] = side.state()["time"]
                break
            time.sleep(0.005)
        side.close()

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    return thread, done


def inject_when_moved(emu, fault: str, q0, angle_deg: float = 3.0) -> threading.Thread:
    """Inject ``fault`` once the twin arm's first joint is ``angle_deg`` past q0."""
    return when_moved(emu, q0, lambda side: side.inject(fault), angle_deg)[0]


def log_until(emu, t0: float, until: float) -> CycleLog:
    """The cycle log from controller time t0, once the controller has run past ``until``."""
    wait_for(lambda: emu.side.state()["time"] > until, timeout=30.0)
    return CycleLog.since(emu, t0)


def teleport(emu, robot, q) -> None:
    """Put the twin arm at q (side channel) and wait until the driver reads it there."""
    emu.side.set_joints(q)
    wait_for(lambda: np.allclose(robot.joint_positions(), q, atol=1e-5))


def commands(emu) -> dict:
    return emu.side.state()["commands"]


# --------------------------------------------------------------------------- the library

def test_installed_ur_rtde_is_1_6_5_and_has_every_method_the_driver_calls():
    from hardware.ur5e.library import load_ur_rtde, missing_methods

    assert metadata.version("ur-rtde") == "1.6.5"
    assert missing_methods(load_ur_rtde()) == []


def test_settings_refuse_bad_values_naming_the_field(app_cfg):
    good = settings(app_cfg)
    for field, value, pattern in [
        ("host", " ", "host"), ("connect_timeout_s", 0.0, "connect_timeout_s"),
        ("rtde_frequency_hz", 1000.0, "rtde_frequency_hz"), ("start_tolerance", math.nan, "start_tolerance"),
        ("contact_force_limit", -1.0, "contact_force_limit"), ("tcp_offset", (0.0, 0.0, 0.15), "tcp_offset"),
        ("tcp_tolerance", math.inf, "tcp_tolerance"), ("payload_mass", 9.0, "payload_mass"),
        ("payload_cog", (0.0, 0.0), "payload_cog"), ("payload_cog", (0.0, 0.0, math.nan), "payload_cog"),
        ("payload_cog_tolerance", -0.001, "payload_cog_tolerance"),
        ("watchdog_hz", 9.9, r"watchdog_hz must be a finite number in \[10, 500\]"), ("watchdog_hz", math.nan, "watchdog_hz"),
        ("watchdog_hz", math.inf, "watchdog_hz"),
    ]:
        with pytest.raises(ValueError, match=pattern):
            dataclasses.replace(good, **{field: value})
    assert good.tcp_offset == push_rod_tcp(app_cfg.robot.tool_rod_length) == (0.0, 0.0, 0.15, 0.0, 0.0, 0.0)
    assert good.watchdog_hz == app_cfg.robot.watchdog_hz == 10.0  # from [robot], the packaged default
    assert dataclasses.replace(good, watchdog_hz=10.0).watchdog_hz == 10.0  # 10 Hz itself is allowed


# --------------------------------------------------------------------------- connect

def test_connect_reports_the_arm_at_home(robot, app_cfg):
    st = robot.status()
    assert st.ok and st.mode == RobotMode.IDLE
    q = robot.joint_positions()
    assert np.allclose(q, app_cfg.robot.home_joints, atol=1e-3)
    assert np.allclose(robot.flange_pose(), fk_dh(q), atol=1e-12)
    assert robot.polyscope_version.startswith("5.")


def test_connect_reads_which_arm_it_is(robot, emu):
    from hardware.types import DeviceIdentity

    assert robot.identity == DeviceIdentity("robot", "UR5", emu.settings.serial_number, "PolyScope 5.15.0.0")
    line = robot.check_report().lines[0]
    assert "model UR5" in line and f"serial {emu.settings.serial_number}" in line and "PolyScope 5.15.0.0" in line
    # What connect checked, the line the app prints after the identity.
    assert robot.connect_checks.startswith("checked at connect: Remote Control; TCP, payload and its centre of gravity "
                                           "as the push rod's; speed slider 100 %; RTDE watchdog 10 Hz armed; "
                                           "kinematics 0.00 mm / 0.000 deg off the controller's TCP pose with the "
                                           "nominal model, 0.00 mm / 0.000 deg with the fitted one")


@pytest.mark.parametrize("model, version, shown", [
    ("UR10", [5, 15, 0, 0], "model 'UR10' with PolyScope 5.15.0.0"),  # an e-Series, not a UR5e
    ("UR5", [3, 15, 8, 0], "model 'UR5' with PolyScope 3.15.8.0"),  # a CB3 UR5
])
def test_an_arm_that_is_not_a_ur5e_with_polyscope_5_is_refused_at_connect(emu, app_cfg, model, version, shown):
    from hardware.ur5e.driver import UR5eRobot

    emu.side.configure(robot_model=model, controller_version=version)
    r = UR5eRobot(settings(app_cfg))
    with pytest.raises(RobotDisconnected) as e:
        r.connect()
    line = str(e.value)
    assert "\n" not in line and shown in line and HOST in line and "UR5e (model 'UR5') with PolyScope 5.x" in line
    assert r.identity is None and r.status().mode == RobotMode.DISCONNECTED
    assert emu.side.state()["programs_started"] == 0  # refused before ur-rtde's control script was uploaded


def test_connect_to_a_host_that_accepts_and_never_answers_ends_within_the_timeout(app_cfg):
    from hardware.ur5e.driver import UR5eRobot

    silent_host = "127.0.0.2"  # a loopback address of its own: the emulator keeps 127.0.0.1
    listeners, accepted = [], []
    for port in (29999, 30004, 30003):
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((silent_host, port))
        s.listen(8)
        listeners.append(s)
    stop = threading.Event()

    def accept(sock):
        sock.settimeout(0.1)
        while not stop.is_set():
            try:
                accepted.append(sock.accept()[0])
            except OSError:
                pass

    threads = [threading.Thread(target=accept, args=(s,), daemon=True) for s in listeners]
    for t in threads:
        t.start()
    try:
        r = UR5eRobot(settings(app_cfg, host=silent_host, connect_timeout_s=1.5))
        t0 = time.monotonic()
        with pytest.raises(RobotDisconnected, match=r"127\.0\.0\.2.*did not answer.*Remote Control.*cable"):
            r.connect()
        elapsed = time.monotonic() - t0
        assert 1.4 < elapsed < 2.5
        assert accepted, "the driver never even connected"
        assert r.status().mode == RobotMode.DISCONNECTED
    finally:
        stop.set()
        for t in threads:
            t.join()
        for s in listeners + accepted:
            s.close()


def test_connect_to_nothing_names_the_address_at_once(app_cfg):
    from hardware.ur5e.driver import UR5eRobot

    r = UR5eRobot(settings(app_cfg, host="127.0.0.3"))
    t0 = time.monotonic()
    with pytest.raises(RobotDisconnected, match=r"127\.0\.0\.3.*refused.*IP address"):
        r.connect()
    assert time.monotonic() - t0 < 1.0


def test_connect_refuses_a_controller_in_local_control(emu, app_cfg):
    from hardware.ur5e.driver import UR5eRobot

    emu.side.inject("remote_off")
    r = UR5eRobot(settings(app_cfg))
    with pytest.raises(RobotDisconnected, match="Local Control.*Remote Control"):
        r.connect()
    assert r.status().mode == RobotMode.DISCONNECTED


def test_tool_settings_that_are_not_the_push_rod_are_refused_before_moving(emu, app_cfg):
    from hardware.ur5e.driver import UR5eRobot

    # The controller (the emulator) has the 0.15 m rod and 0.15 kg; this driver expects others.
    r = UR5eRobot(settings(app_cfg, tcp_offset=push_rod_tcp(0.20), payload_mass=0.5))
    r.connect()
    try:
        st = r.status()
        assert st.mode == RobotMode.FAULT and not st.ok
        assert "TCP offset" in st.message and "50.0 mm" in st.message and "payload is 0.150 kg" in st.message
        q0 = r.joint_positions()
        q1 = q0 + np.radians([5, 0, 0, 0, 0, 0])
        with pytest.raises(MotionRefused, match="tool settings do not match the push rod"):
            r.execute(smooth_move(q0, q1, 1.0))
        assert commands(emu).get("servoj", 0) == 0
        assert np.allclose(r.joint_positions(), q0, atol=1e-5)
    finally:
        r.disconnect()


def test_a_payload_centre_of_gravity_that_is_not_the_tools_is_refused_before_moving(emu, app_cfg):
    from hardware.ur5e.driver import UR5eRobot

    cog = app_cfg.robot.payload_cog_m
    emu.side.configure(payload_cog=[cog[0], cog[1], cog[2] + 0.02])  # 20 mm off, the tolerance is 10 mm
    r = UR5eRobot(settings(app_cfg))
    r.connect()
    try:
        st = r.status()
        assert st.mode == RobotMode.FAULT and not st.ok
        assert "payload centre of gravity is [0.0000, -0.0280, 0.0650] m" in st.message and "20.0 mm off" in st.message
        q0 = r.joint_positions()
        with pytest.raises(MotionRefused, match="tool settings do not match the push rod"):
            r.execute(smooth_move(q0, q0 + np.radians([5, 0, 0, 0, 0, 0]), 1.0))
        assert commands(emu).get("servoj", 0) == 0
    finally:
        r.disconnect()


# --------------------------------------------------------------------------- refusals before moving

def test_a_trajectory_outside_the_configured_joint_range_is_refused(robot, emu, app_cfg):
    lo, hi = app_cfg.robot.joint_range
    q0 = app_cfg.robot.home_joints.copy()
    q0[5] = hi[5] - math.radians(5.0)  # wrist 3, 5 deg inside its range (the UR5e itself turns to 360)
    teleport(emu, robot, q0)
    with pytest.raises(MotionRefused, match=r"joint limit: wrist_3 at 90.\d deg outside \[-270, 90\] deg"):
        robot.execute(smooth_move(q0, q0 + np.radians([0, 0, 0, 0, 0, 10]), 1.0))
    assert commands(emu).get("servoj", 0) == 0


def test_a_three_position_enabling_stop_is_named_as_polyscope_names_it(robot, emu):
    emu.side.inject("enabling_stop")
    wait_for(lambda: robot.status().mode == RobotMode.FAULT)
    shown = "safetystatus SYSTEM_THREE_POSITION_ENABLING_STOP (13): the three-position enabling device was released"
    assert f"the safety mode is safeguard stop, not normal ({shown}): nothing moves" in robot.status().message
    q0 = robot.joint_positions()
    with pytest.raises(MotionRefused) as e:
        robot.execute(smooth_move(q0, q0 + np.radians([5, 0, 0, 0, 0, 0]), 1.0))
    assert shown in str(e.value)
    assert commands(emu).get("servoj", 0) == 0
    emu.side.clear("enabling_stop")
    wait_for(lambda: robot.status().ok)


def test_a_three_position_enabling_stop_mid_motion_is_named_in_the_fault_line(robot, emu):
    q0 = robot.joint_positions()
    thread = inject_when_moved(emu, "enabling_stop", q0)
    with pytest.raises(ProtectiveStop) as e:
        robot.execute(smooth_move(q0, q0 + np.radians([20, 0, 0, 0, 0, 0]), 2.0))
    thread.join(10.0)
    line = str(e.value)
    assert "left normal mode (safeguard stop) at t = " in line
    assert "(safetystatus SYSTEM_THREE_POSITION_ENABLING_STOP (13): the three-position enabling device was released); " \
           "stopped" in line
    assert "\n" not in line
    emu.side.clear("enabling_stop")



def test_a_trajectory_not_starting_at_the_measured_joints_is_refused(robot, emu):
    q0 = robot.joint_positions()
    elsewhere = q0 + np.radians([3, 0, 0, 0, 0, 0])
    with pytest.raises(MotionRefused, match="start: the first point is 3.00 deg from the measured shoulder_pan"):
        robot.execute(smooth_move(elsewhere, elsewhere + np.radians([5, 0, 0, 0, 0, 0]), 1.0))
    assert commands(emu).get("servoj", 0) == 0
    assert np.allclose(robot.joint_positions(), q0, atol=1e-5)
    assert robot.status().ok


def test_a_non_normal_safety_mode_is_refused(robot, emu):
    emu.side.inject("reduced_mode")
    wait_for(lambda: robot.status().mode == RobotMode.FAULT)
    assert "reduced" in robot.status().message
    q0 = robot.joint_positions()
    with pytest.raises(MotionRefused, match="safety mode is reduced, not normal"):
        robot.execute(smooth_move(q0, q0 + np.radians([5, 0, 0, 0, 0, 0]), 1.0))
    assert commands(emu).get("servoj", 0) == 0
    emu.side.clear("reduced_mode")
    wait_for(lambda: robot.status().ok)


# --------------------------------------------------------------------------- motion

@pytest.mark.slow
def test_a_planned_push_runs_to_its_last_point_and_moves_the_box(robot, emu, app_cfg):
    """Judged from the emulator's cycle log, in controller time: what the host's load cannot
    change. How closely the servos follow a stream is the offline servo test's
    (tests/test_ur_emulator.py): on a loaded host the points arrive unevenly and the
    servos' answer to that says nothing about the driver."""
    from hardware.sim.ur_controller.script import SERVO_STOP
    from hardware.ur5e.driver import SETTLE_TOLERANCE
    from hardware.ur5e.servo import servo_stream
    from policies.push import Push
    from tso_app.cell import make_planner

    q_home = robot.joint_positions()
    push = Push("push_target", (0.0, 0.05), (np.array([[-0.07, 0.0, 0.01], [0.05, 0.0, 0.01]]),))
    plan = make_planner(app_cfg).plan_push(push, q_home)
    assert plan.ok, plan.reason
    traj = plan.trajectory
    period = robot.settings.period_s
    points = servo_stream(traj, period).q
    st0 = emu.side.state()
    box_before = np.array(st0["objects"]["target"]["T_table_object"])[:3, 3]
    q_end = robot.execute(traj)
    rep = robot.last_execution
    wait_for(lambda: emu.side.state()["reference_mode"] == "hold")
    st = emu.side.state()
    log = CycleLog.since(emu, st0["time"])
    # Every point reached the servos, in order: none skipped but where the next ones overwrote
    # it in the same cycle (a late host), and the settling repeated the last one.
    idx = stream_taken(log, points, to_the_end=False)
    servo = np.nonzero(log.command == SERVOJ)[0]
    stop = log.first(SERVO_STOP)
    assert servo[-1] < stop and rep.cycles >= len(points)
    assert idx[-1] >= len(points) - log.new_packages[stop]  # the servoStop overwrote those that came with it
    # One package per servoJ: the stream and the settling (rep.cycles), and the servoStop's.
    packages = int(np.sum(log.new_packages[servo[0]:stop + 1]))
    assert rep.cycles <= packages <= rep.cycles + 2
    # In real time, not faster: the driver waits out each period, so it took at least the
    # planned duration of wall time, and the controller (whose clock keeps the wall's within
    # its loop's counted lateness) took the points over as long, less that slack.
    span = log.time[servo[np.argmax(idx == idx[-1])]] - log.time[servo[0]]
    assert rep.duration_s >= (rep.cycles - 1) * period
    assert (idx[-1] - 1) * period - clock_slack(st) <= span <= rep.duration_s + clock_slack(st)
    # Ends at the planned last point (back at the observation pose), at rest.
    assert np.max(np.abs(q_end - traj.positions[-1])) < math.radians(0.05)
    assert np.allclose(q_end, q_home, atol=math.radians(0.05))
    assert np.max(np.abs(log.joints[-1] - points[-1])) < SETTLE_TOLERANCE
    # The push met the box (the fingertip on the box is intended contact: no stop) and moved it.
    assert 0.1 < rep.max_contact_force < app_cfg.safety.push_force_limit
    box_after = np.array(st["objects"]["target"]["T_table_object"])[:3, 3]
    # Pushed along +x by at least most of the push. No upper bound: how far the box slides after
    # the finger leaves it is the twin's physics, and a loaded host's bursts of packages kick it
    # (14 cm once, against 5-8 cm idle); the finger's own path is checked point by point above.
    assert box_after[0] - box_before[0] > 0.05
    assert st["protective_stops"] == 0 and robot.status().ok


def test_pushing_the_rod_into_the_table_is_a_protective_stop_from_the_contact(robot, emu, app_cfg):
    q_above, traj = descent(app_cfg, depth=0.03)
    teleport(emu, robot, q_above)
    t0 = emu.side.state()["time"]
    with pytest.raises(ProtectiveStop, match="protective stop at t = .*descend"):
        robot.execute(traj)
    st = emu.side.state()
    assert st["protective_stops"] == 1 and "N contact between fingertip and table_top" in st["reason"]
    # In controller time: the stop is the first cycle whose contact was above the limit.
    limit = st["force_limit"]
    wait_for(lambda: np.max(np.ptp(CycleLog.since(emu, emu.side.state()["time"] - 0.05).joints, axis=0)) < 1e-7,
             timeout=5.0)  # the braked arm settles against the table
    log = CycleLog.since(emu, t0)
    stop = int(np.argmax(log.safety_mode == SafetyMode.PROTECTIVE_STOP))
    assert stop == int(np.argmax(log.contact_force > limit)) and np.all(log.safety_mode[:stop] == SafetyMode.NORMAL)
    # Stopped near the surface (fingertip radius 5 mm), not at the end of the descent.
    z = (np.linalg.inv(app_cfg.table.T_base_table) @ np.append(fingertip(robot.joint_positions(), 0.15), 1.0))[2]
    assert -0.002 < z < 0.008
    status = robot.status()
    assert status.protective_stop and status.mode == RobotMode.PROTECTIVE_STOP
    # Refused while stopped; the unlock needs a person's confirmation.
    with pytest.raises(ProtectiveStop, match="refused to move"):
        robot.execute(traj)
    with pytest.raises(MotionRefused, match="confirm=True"):
        robot.unlock_protective_stop(confirm=False)
    assert robot.status().protective_stop
    # The person removes the cause: the arm back off the table, where it was 0.2 s before the
    # fingertip met it (~1 cm above). (Left pressing on it, the arm rests with a force that a
    # hard impact can leave above the limit, a loaded host's bursts of points make the impact
    # hard, and the controller then stops again the cycle after the unlock: the driver says
    # so, "did not return to normal". Just clear of the surface, the arm's sag under the
    # servos presses it on again.)
    touch = int(np.argmax(log.contact_force > 0.0))
    assert touch > 100
    emu.side.set_joints(log.joints[touch - 100])
    robot.unlock_protective_stop(confirm=True)
    assert robot.status().ok
    # Usable again: lift back to where the descent began.
    q_now = robot.joint_positions()
    q_end = robot.execute(smooth_move(q_now, q_above, 1.0, "lift"))
    assert np.max(np.abs(q_end - q_above)) < math.radians(0.05)
    assert emu.side.state()["programs_started"] >= 2  # the unlock restarted the control script


def test_the_driver_stops_on_tcp_force_above_its_limit(emu, app_cfg):
    from hardware.ur5e.driver import UR5eRobot

    # The controller's own collision detection switched off (a 1 MN limit): only the driver's
    # limit while pushing ([safety] push_force_limit, 50 N) can stop the descent into the table,
    # with a protective stop on the controller. (With a real controller's limit above the
    # driver's, which fires first depends on how late the host is: the driver reads the force
    # on the host, after the network and its own loop; the contact here rises to 150 N within
    # a few cycles, so a loaded host can let a 500 N limit win. The controller's limit is the
    # hard one; the driver's is checked on every reading it gets.)
    emu.side.configure(force_limit=1e6)
    r = UR5eRobot(settings(app_cfg))
    r.connect()
    try:
        q_above, traj = descent(app_cfg, depth=0.03)
        teleport(emu, r, q_above)
        t0 = emu.side.state()["time"]
        limit = app_cfg.safety.push_force_limit
        with pytest.raises(ProtectiveStop, match=r"N at the TCP \(20 ms mean\) while pushing at t = .* \(descend\) "
                                                 rf"\(limit {limit:.0f} N\): protective stop raised on the controller") as e:
            r.execute(traj)
        st = emu.side.state()
        assert st["protective_stops"] == 1 and "requested by the client" in st["reason"]
        assert r.status().protective_stop
        # In controller time: the stop came after the TCP force the controller sent exceeded the
        # limit (the driver's figure is a mean of what it was sent), not before, and the
        # figure the driver reports is no more than the controller sent before the stop.
        log = log_until(emu, t0, st["time"])
        stop = int(np.argmax(log.safety_mode == SafetyMode.PROTECTIVE_STOP))
        assert log.safety_mode[stop] == SafetyMode.PROTECTIVE_STOP and np.all(log.safety_mode[:stop] == SafetyMode.NORMAL)
        reported = float(str(e.value).split(": ")[1].split(" N")[0])
        assert limit - 0.05 <= reported <= np.max(log.tcp_force[:stop]) + 0.05  # the message rounds to 0.1 N
        assert np.max(log.tcp_force[:stop]) > limit and np.max(log.contact_force[:stop]) < 1e6
    finally:
        r.disconnect()


def test_a_push_that_meets_the_guard_force_ends_there_without_a_fault(emu, app_cfg):
    from hardware.ur5e.driver import SERVO_LOOKAHEAD_S, SETTLE_TOLERANCE, UR5eRobot
    from hardware.ur5e.servo import servo_stream
    from hardware.types import FORCE_WINDOW_S
    from policies.push import Push
    from tso_app.cell import make_planner

    from hardware.sim.scene import ObjectSpec, SceneSpec, yaw_quat

    # The push of the test above, through a 500 g box: it takes ~10 N (carried to the end, the
    # box moves ~7 cm); a guard of 1 N ([safety] push_guard_force is 35 N: pushes that jam)
    # ends it where the finger meets the box, with no fault: the stream stops, goes back a
    # little along the path it came, and holds there. The limit is raised to the most the
    # settings allow, so that it is the guard that is tested (the limit has its own test): how
    # far the finger goes on before the driver reads the force is the host's lateness, and
    # the meeting's first few cycles reach ~50 N.
    half = (0.015, 0.015, 0.01)
    box = ObjectSpec("target", half, (0.0, 0.0, half[2]), yaw_quat(0.0), True, (0.9, 0.1, 0.1, 1.0), mass=0.5)
    emu.side.load_scene(SceneSpec("emulator", 0, [box]), joints=app_cfg.robot.home_joints)
    r = UR5eRobot(settings(app_cfg, push_guard_force=1.0, push_force_limit=MAX_CONTACT_FORCE_LIMIT))
    r.connect()
    try:
        q_home = r.joint_positions()
        planner = make_planner(app_cfg)
        push = Push("push_target", (0.0, 0.05), (np.array([[-0.07, 0.0, 0.01], [0.05, 0.0, 0.01]]),))
        plan = planner.plan_push(push, q_home)
        assert plan.ok, plan.reason
        traj = plan.trajectory
        period = r.settings.period_s
        t0 = emu.side.state()["time"]
        q_end = r.execute(traj)
        g = r.last_guard_stop
        assert g is not None and g.guard_n == 1.0 and 1.0 < g.force_n < r.settings.push_force_limit
        pushing = traj.times[np.array(traj.segments) == "push"]
        assert pushing[0] < g.time_s < pushing[-1]
        st = emu.side.state()
        assert st["protective_stops"] == 0 and r.status().ok
        # In controller time: the controller took the planned stream up to the point where the
        # guard tripped and no further, then the same points back, as far as the arm trails
        # (the lookahead) plus one force window, and the arm came to rest on the last.
        k = int(round(g.time_s / period)) - 1
        points = servo_stream(traj, period).q
        back = max(int(round(SERVO_LOOKAHEAD_S / period)), 1) + int(round(FORCE_WINDOW_S / period))
        taken = np.concatenate([points[:k + 1], points[k - back:k][::-1]])
        log = CycleLog.since(emu, t0)
        idx = stream_taken(log, taken)
        servo = np.nonzero(log.command == SERVOJ)[0]
        assert np.max(np.abs(log.joints[-1] - taken[-1])) < SETTLE_TOLERANCE
        # The guard tripped on a force the controller had sent: above 1 N before the way back.
        turn = servo[int(np.argmax(idx > k))]
        assert np.max(log.tcp_force[:turn]) > 1.0
        # The finger met the box: it moved on (how far is the host's: a late reading lets the
        # finger go on, and a burst of points makes the meeting a kick that slides the box).
        T_tb = np.linalg.inv(app_cfg.table.T_base_table)

        def tip(q):
            return (T_tb @ np.append(fingertip(q, 0.15), 1.0))[:3]

        assert st["objects"]["target"]["T_table_object"][0][3] > 0.0
        # Held at push height on the line, short of where the guard tripped, not sent on to
        # lift and return: the caller lifts it off.
        tip_end, tip_trip = tip(q_end), tip(points[k])
        assert abs(tip_end[2] - 0.01) < 0.002 and abs(tip_end[1]) < 0.002
        assert -0.07 < tip_end[0] < tip_trip[0]
        time.sleep(0.1)
        assert np.allclose(r.joint_positions(), q_end, atol=math.radians(0.05))
        retreat = planner.plan_retreat(r.joint_positions(), q_home)
        assert retreat.ok, retreat.reason
        q_back = r.execute(retreat.trajectory)
        assert np.max(np.abs(q_back - q_home)) < math.radians(0.05) and r.last_guard_stop is None
    finally:
        r.disconnect()


def test_the_guard_must_be_below_the_limit(app_cfg):
    good = settings(app_cfg)
    assert good.push_guard_force == app_cfg.safety.push_guard_force
    for bad in (good.push_force_limit, 80.0, 0.0, math.nan):
        with pytest.raises(ValueError, match="push_guard_force"):
            dataclasses.replace(good, push_guard_force=bad)
    assert dataclasses.replace(good, push_guard_force=None).push_guard_force is None


def test_the_check_tool_reports_a_controller_it_cannot_reach(capsys):
    from hardware.ur5e.__main__ import main

    # Nothing serves on this loopback address (the emulator binds 127.0.0.1): refused at once.
    assert main(["--check", "--host", "127.0.0.3", "--connect-timeout", "5"]) == 3
    assert "not connected: cannot reach the UR5e controller at 127.0.0.3" in capsys.readouterr().err


def test_an_injected_protective_stop_mid_motion_stops_the_arm(robot, emu):
    from hardware.ur5e.servo import servo_stream

    q0 = robot.joint_positions()
    traj = smooth_move(q0, q0 + np.radians([20, 0, 0, 0, 0, 0]), 2.0)
    t0 = emu.side.state()["time"]
    timer, injected = when_moved(emu, q0, lambda side: side.inject("protective_stop"))
    with pytest.raises(ProtectiveStop, match="the controller raised a protective stop"):
        robot.execute(traj)
    timer.join()
    assert "time" in injected, "the arm never moved 3 deg"
    # In controller time: the stop took the stream mid-motion (past the 3 deg it waited for,
    # far from the end at 20 deg), the script stopped there and the brakes held the arm
    # within a cycle's travel of where it was.
    log = log_until(emu, t0, injected["time"] + 0.2)
    stream_taken(log, servo_stream(traj, robot.settings.period_s).q, to_the_end=False)
    moving = np.nonzero(log.command == SERVOJ)[0]
    halt = moving[-1] + 1  # the first cycle the script no longer ran
    assert log.command[halt] == 0 and log.time[halt - 1] <= injected["time"]  # the last streaming cycle came first
    q_halt, q_rest = log.joints[halt], log.joints[-1]
    assert math.radians(2.5) < q_halt[0] - q0[0] < math.radians(17)  # the brake may give back a little of the 3 deg
    assert np.max(np.abs(q_rest - q_halt)) < math.radians(0.05)
    assert np.max(np.ptp(log.joints[halt + 10:], axis=0)) < 1e-6  # and it stays stopped
    assert np.allclose(robot.joint_positions(), q_rest, atol=1e-6)
    robot.unlock_protective_stop(confirm=True)
    assert robot.status().ok


def test_an_emergency_stop_mid_motion(robot, emu):
    q0 = robot.joint_positions()
    q1 = q0 + np.radians([20, 0, 0, 0, 0, 0])
    timer = inject_when_moved(emu, "emergency_stop", q0)
    with pytest.raises(EmergencyStop, match=r"emergency stop at t = .* \(safetystatus ROBOT_EMERGENCY_STOP \(7\): the "
                                            r"pendant's emergency stop is pressed\): release the button"):
        robot.execute(smooth_move(q0, q1, 2.0))
    timer.join()
    st = robot.status()
    assert st.emergency_stop and st.mode == RobotMode.EMERGENCY_STOP
    with pytest.raises(EmergencyStop, match="refused to move"):
        robot.execute(smooth_move(robot.joint_positions(), q0, 1.0))
    with pytest.raises(EmergencyStop, match="cannot unlock"):
        robot.unlock_protective_stop(confirm=True)
    # A person releases the button and powers on: the driver starts its script again.
    emu.side.clear("emergency_stop")
    wait_for(lambda: robot.status().mode == RobotMode.FAULT)
    assert "control script is not running" in robot.status().message
    robot.unlock_protective_stop(confirm=True)
    assert robot.status().ok


def test_a_dropped_connection_mid_motion(robot, emu, app_cfg):
    from hardware.ur5e.driver import STALE_DATA_S
    from hardware.ur5e.servo import servo_stream

    q0 = robot.joint_positions()
    traj = smooth_move(q0, q0 + np.radians([20, 0, 0, 0, 0, 0]), 2.0)
    counting = _CountingCycles(robot)
    dropped: dict = {}

    def drop(side):
        dropped["wall"], dropped["cycles"] = time.monotonic(), counting.cycles
        side.inject("drop")

    timer, moved = when_moved(emu, q0, drop)
    with pytest.raises(RobotDisconnected, match="127.0.0.1"):
        robot.execute(traj)
    raised = time.monotonic()
    timer.join()
    assert "time" in moved, "the arm never moved 3 deg"
    # Counted at the client: the driver stopped its cycles on the lost link, not at the end of
    # the stream and its settling: within STALE_DATA_S of wall time at most (each cycle waits
    # out its period, so a loaded host runs fewer cycles in it, never more), and a few for the
    # packages already under way.
    period = robot.settings.period_s
    assert dropped["cycles"] < len(servo_stream(traj, period).q) / 2
    assert counting.cycles - dropped["cycles"] <= STALE_DATA_S / period + 5
    # The driver raises soon after the drop, ur-rtde's own reconnect attempt included (under
    # 3 s from the drop, loaded host or not): a hang guard, far below the 15 s ur-rtde can
    # block. Measured from the drop, not from the start: a loaded host takes longer to move 3 deg.
    assert raised - dropped["wall"] < 5.0
    # Nothing came from the host since the drop: the RTDE watchdog stopped the program, and
    # the arm came to rest (without the watchdog the controller held the last servo target).
    wait_for(lambda: emu.side.state()["reference_mode"] == "hold", timeout=2.0)
    state = emu.side.state()
    assert state["watchdog"]["stops"] == 1 and not state["program_running"]
    assert max(map(abs, state["joint_velocities"])) < 1e-3
    assert robot.status().mode == RobotMode.DISCONNECTED
    with pytest.raises(RobotDisconnected, match="not connected"):
        robot.joint_positions()
    emu.side.clear("drop")
    wait_for(lambda: all(listening(emu.host, p) for p in (emu.settings.ports.rtde, emu.settings.ports.dashboard,
                                                      emu.settings.ports.script)), timeout=5.0)  # the ports open again
    robot.connect()
    assert robot.status().ok


class _CountingCycles:
    """Counts the driver's servo cycles begun (each sends one servoJ on a live link): what the
    driver sent, whenever the controller gets it (a loaded host delivers packages late, in
    bursts). The cycle runs in the ur-rtde process; it is counted as the driver sends it."""

    def __init__(self, robot):
        self.cycles = 0
        call = robot._call

        def counting(fn, *args, what: str = "", **kw):
            if what == "servoJ cycle":
                self.cycles += 1
            return call(fn, *args, what=what, **kw)

        robot._call = counting

    @property
    def servoj_calls(self) -> int:
        return self.cycles


def test_stop_from_another_thread_stops_the_motion(robot, emu):
    from hardware.errors import HardwareFault
    from hardware.sim.ur_controller.script import SERVO_STOP
    from hardware.ur5e.driver import STOP_DECELERATION
    from hardware.ur5e.servo import servo_stream

    q0 = robot.joint_positions()
    traj = smooth_move(q0, q0 + np.radians([20, 0, 0, 0, 0, 0]), 2.0)
    period = robot.settings.period_s
    points = servo_stream(traj, period).q
    counting = _CountingCycles(robot)
    t0 = emu.side.state()["time"]
    sent = {}

    def stop(side):
        robot.stop()
        sent["at_return"] = counting.servoj_calls

    thread, stopped = when_moved(emu, q0, stop)
    with pytest.raises(HardwareFault, match="stopped on request"):
        robot.execute(traj)
    thread.join()
    assert "time" in stopped, "the arm never moved 3 deg"
    # After stop() returned the driver began at most one more servoJ (the check comes after
    # each cycle's); the controller took the points sent, in order, up to one of the last
    # (the servoStop's package overwrites those that arrived with it in its cycle), then the
    # servoStop and no servoj after it.
    n_sent = counting.servoj_calls
    assert n_sent - sent["at_return"] <= 1, f"{n_sent - sent['at_return']} servoJ calls after stop() returned"
    log = log_until(emu, t0, stopped["time"] + 0.3)
    idx = stream_taken(log, points[:n_sent], to_the_end=False)
    stop_cycle = log.first(SERVO_STOP)
    assert idx[-1] >= n_sent - log.new_packages[stop_cycle]
    assert np.all(log.command[stop_cycle:] != SERVOJ)
    # Then the reference went on by no more than the stop's deceleration distance from its
    # speed as the stop came (measured: a loaded host's bursts of points make it extrapolate
    # faster than the stream) and a cycle, from a point of the last ones sent; the arm at
    # rest on it.
    at_return = points[sent["at_return"] - 1]
    v = float(np.max(np.abs(np.diff(log.reference[stop_cycle - 4:stop_cycle], axis=0)))) / period
    step = float(np.max(np.abs(np.diff(points, axis=0))))
    late = max(n_sent - sent["at_return"], int(log.new_packages[stop_cycle]))
    travel = late * step + v ** 2 / (2 * STOP_DECELERATION) + v * period
    beyond = float(np.max(np.abs(log.reference[-1] - at_return)))
    assert beyond <= travel, f"the stop ended {math.degrees(beyond):.3f} deg past the stream, {math.degrees(travel):.3f} allowed"
    assert np.max(np.abs(log.joints[-1] - log.reference[-1])) < 1e-5
    q_rest = log.joints[-1]
    assert np.max(np.ptp(log.joints[-25:], axis=0)) < 1e-6  # at rest
    # Mid-motion: about the 3 deg the watcher waited for (the arm leads the last point taken by
    # a cycle or so), far from the end at 20 deg.
    assert math.radians(2.5) < q_rest[0] - q0[0] < math.radians(17)
    assert robot.status().ok  # a stop on request needs no unlock


def test_the_registry_builds_the_driver_from_its_settings(app_cfg):
    from hardware.factory import make_robot
    from hardware.interfaces import Robot
    from hardware.ur5e.driver import UR5eRobot

    r = make_robot("ur5e", settings(app_cfg))
    assert isinstance(r, UR5eRobot) and isinstance(r, Robot)
    assert r.status().mode == RobotMode.DISCONNECTED  # built, not connected
    with pytest.raises(TypeError, match="takes UR5eSettings"):
        make_robot("ur5e", object())


def test_stop_and_disconnect_are_safe_in_any_state(emu, app_cfg):
    from hardware.ur5e.driver import UR5eRobot

    r = UR5eRobot(settings(app_cfg))
    r.stop()
    r.disconnect()
    assert r.status().mode == RobotMode.DISCONNECTED
    r.connect()
    r.stop()
    r.disconnect()
    r.disconnect()
    assert r.status().mode == RobotMode.DISCONNECTED


# --------------------------------------------------------------------------- at the Python boundary
# What the emulator cannot make the real client do on cue (a call that never returns, NaN
# joints, a frozen clock), against fakes that carry ur-rtde 1.6.5's method names only.

class _FakeDashboard:
    def __init__(self, hostname, port=29999, verbose=False):
        pass

    def connect(self, timeout_ms=2000):
        pass

    def isConnected(self):
        return True

    def isInRemoteControl(self):
        return True

    def polyscopeVersion(self):
        return "5.15.0.0"

    def getRobotModel(self):
        return "UR5"

    def getSerialNumber(self):
        return "20235500001"

    def safetystatus(self):
        return "Safetystatus: NORMAL"

    def disconnect(self):
        pass


class _FakeReceive:
    q = np.radians([7.3, -97.2, -51.2, -121.6, 90.0, -82.7])
    frozen_clock = False
    joints_value = None

    def __init__(self, hostname, frequency=-1.0, variables=(), *args):
        self.t = 0.0

    def isConnected(self):
        return True

    def getTimestamp(self):
        if not self.frozen_clock:
            self.t += 0.002
        return self.t

    def getActualQ(self):
        return list(self.q) if self.joints_value is None else self.joints_value

    def getActualQd(self):
        return [0.0] * 6

    def getActualTCPForce(self):
        return [0.0] * 6

    def getSafetyMode(self):
        return 1

    def getRobotMode(self):
        return 7

    def isProtectiveStopped(self):
        return False

    def isEmergencyStopped(self):
        return False

    def getRuntimeState(self):
        return 2

    def getPayload(self):
        return 0.15

    def getPayloadCog(self):
        return [0.0, -0.028, 0.045]

    def getSpeedScalingCombined(self):
        return 1.0

    def getActualTCPPose(self):
        from hardware.ur5e.pose import matrix_to_pose, pose_to_matrix

        return list(matrix_to_pose(fk_dh(np.asarray(self.getActualQ(), dtype=float))
                                   @ pose_to_matrix([0.0, 0.0, 0.15, 0.0, 0.0, 0.0])))

    def disconnect(self):
        pass


class _FakeControl:
    servo_result = True
    release = threading.Event()  # servoJ blocks on it when servo_hangs
    servo_hangs = False

    def __init__(self, hostname, frequency=-1.0, *args):
        pass

    def isProgramRunning(self):
        return True

    def isConnected(self):
        return True

    def getTCPOffset(self):
        return [0.0, 0.0, 0.15, 0.0, 0.0, 0.0]

    def zeroFtSensor(self):
        return True

    def setWatchdog(self, min_frequency=10.0):
        return True

    def kickWatchdog(self):
        return True

    def getForwardKinematics(self, q, tcp_offset):
        """A controller with the nominal kinematics (no calibration)."""
        from hardware.ur5e.pose import matrix_to_pose, pose_to_matrix

        return list(matrix_to_pose(fk_dh(np.asarray(q, dtype=float)) @ pose_to_matrix(tcp_offset)))

    def isJointsWithinSafetyLimits(self, q):
        return True

    def isPoseWithinSafetyLimits(self, pose):
        return True

    def initPeriod(self):
        return time.monotonic()

    def waitPeriod(self, t0):
        time.sleep(max(0.002 - (time.monotonic() - t0), 0.0))

    def servoJ(self, q, speed, acceleration, t, lookahead_time, gain):
        if self.servo_hangs:
            self.release.wait(10.0)
        return self.servo_result

    def servoStop(self, a=10.0):
        return True

    def stopJ(self, a=2.0, asynchronous=False):
        return None

    def stopScript(self):
        pass

    def disconnect(self):
        pass


@pytest.fixture
def fake_robot(monkeypatch, app_cfg):
    import types

    import hardware.ur5e.driver as drv
    from hardware.ur5e.library import UrRtde
    from hardware.ur5e.link import start_link_in_thread

    lib = UrRtde(types.SimpleNamespace(RTDEControlInterface=_FakeControl),
                 types.SimpleNamespace(RTDEReceiveInterface=_FakeReceive),
                 types.SimpleNamespace(DashboardClient=_FakeDashboard))
    monkeypatch.setattr(drv, "start_link", lambda name: start_link_in_thread(lib))
    monkeypatch.setattr(drv, "probe_dashboard", lambda host, deadline: "Connected: Universal Robots Dashboard Server")
    monkeypatch.setattr(drv, "probe_rtde", lambda host, deadline: None)
    for cls, name in ((_FakeReceive, "joints_value"), (_FakeReceive, "frozen_clock"), (_FakeControl, "servo_result"),
                      (_FakeControl, "servo_hangs")):
        monkeypatch.setattr(cls, name, getattr(cls, name))
    r = drv.UR5eRobot(settings(app_cfg, host="fake-ur5e"))
    r.connect()
    yield r
    _FakeControl.release.set()  # let a hung call return before the interpreter exits
    r.disconnect()
    _FakeControl.release.clear()


def test_the_fakes_use_only_names_the_real_ur_rtde_has():
    from hardware.ur5e.library import load_ur_rtde

    lib = load_ur_rtde()
    for fake, real in ((_FakeControl, lib.rtde_control.RTDEControlInterface),
                       (_FakeReceive, lib.rtde_receive.RTDEReceiveInterface),
                       (_FakeDashboard, lib.dashboard_client.DashboardClient)):
        names = [n for n, v in vars(fake).items() if callable(v) and not n.startswith("_")]
        assert names and [n for n in names if not hasattr(real, n)] == []


def test_a_library_call_that_never_returns_is_cut_off_by_its_deadline(fake_robot):
    _FakeControl.servo_hangs = True
    q0 = fake_robot.joint_positions()
    t0 = time.monotonic()
    with pytest.raises(RobotDisconnected, match="servoJ cycle did not return within 0.5 s.*check the network cable"):
        fake_robot.execute(smooth_move(q0, q0 + np.radians([5, 0, 0, 0, 0, 0]), 1.0))
    assert time.monotonic() - t0 < 1.0
    assert fake_robot.status().mode == RobotMode.DISCONNECTED
    fake_robot.stop()  # safe, and returns at once, with the worker stuck
    with pytest.raises(RobotDisconnected, match="not connected"):
        fake_robot.joint_positions()


def test_joints_that_are_not_six_finite_numbers_are_not_trusted(fake_robot):
    _FakeReceive.joints_value = [0.1, math.nan, 0.0, 0.0, 0.0, 0.0]
    with pytest.raises(RobotDisconnected, match="getActualQ returned .* not 6 finite numbers"):
        fake_robot.joint_positions()
    _FakeReceive.joints_value = []
    with pytest.raises(RobotDisconnected, match="not 6 finite numbers"):
        fake_robot.flange_pose()


def test_a_frozen_controller_clock_means_the_data_stopped(fake_robot):
    _FakeReceive.frozen_clock = True
    q0 = fake_robot.joint_positions()
    t0 = time.monotonic()
    with pytest.raises(RobotDisconnected, match=r"stopped sending data \(2\d\d ms without a new state\)"):
        fake_robot.execute(smooth_move(q0, q0 + np.radians([5, 0, 0, 0, 0, 0]), 1.0))
    assert time.monotonic() - t0 < 1.0


def test_servoj_refused_stops_the_motion(fake_robot):
    _FakeControl.servo_result = False
    q0 = fake_robot.joint_positions()
    with pytest.raises(RobotDisconnected, match="servoJ was refused at t = 0.00 s"):
        fake_robot.execute(smooth_move(q0, q0 + np.radians([5, 0, 0, 0, 0, 0]), 1.0))


# --------------------------------------------------------------------------- calibrate --target-color
def test_calibrate_target_color_checks_the_arm_is_at_the_observation_pose(emu, app_cfg, tmp_path, capsys, monkeypatch):
    """The real cell's --target-color connects to the arm (here the emulator) before the camera:
    away from the observation pose it refuses with one line (exit 4) and never opens the camera;
    at the pose it goes on to the camera."""
    import hardware.factory
    from tso_app.cli import main

    asked = []

    def camera_asked(*args, **kwargs):
        asked.append(args[0])
        raise HardwareFault("the camera was asked for")

    monkeypatch.setattr(hardware.factory, "make_camera", camera_asked)
    argv = ["calibrate", "--target-color", "--yes", "--config-out", str(tmp_path / "target.toml"),
            "--set", "robot.driver=ur5e", "--set", f"robot.host={HOST}"]
    q = app_cfg.robot.home_joints + np.radians([3.0, 0, 0, 0, 0, 0])
    emu.side.set_joints(q)
    wait_for(lambda: np.allclose(emu.side.state()["joints"], q, atol=1e-5))
    assert main(argv) == 4
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["tso-app calibrate: the arm is not at the observation pose: shoulder_pan is 3.0 deg from [robot] "
                   "home_joints_deg (tolerance 1 deg), so the camera does not look where the view is taken from: move "
                   "it there (tso-app home), then try again"]
    assert asked == [] and not (tmp_path / "target.toml").exists()
    emu.side.set_joints(app_cfg.robot.home_joints)
    wait_for(lambda: np.allclose(emu.side.state()["joints"], app_cfg.robot.home_joints, atol=1e-5))
    assert main(argv) == 3  # past the arm's check, to the camera (a hardware fault here)
    assert "the camera was asked for" in capsys.readouterr().err and asked == ["realsense"]
