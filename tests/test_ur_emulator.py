"""The UR controller emulator: its protocol pieces without sockets, then the process through
the real ur-rtde 1.6.5 client and the side channel (one emulator for the module; fixed
ports, so these run serially)."""

from __future__ import annotations

import json
import math
import socket
import struct
import time

import numpy as np
import pytest

from hardware.sim.ur_controller import rtde
from hardware.sim.ur_controller.reference import JointReference
from hardware.sim.ur_controller.script import DONE, READY, ControlScript
from hardware.ur5e.dh import JOINT_LOWER, JOINT_UPPER, MAX_JOINT_SPEED, fk_dh
from ur_helpers import CycleLog, clock_slack, descent, stream_taken, wait_for

HOST = "127.0.0.1"


# --------------------------------------------------------------------------- without a process

def _msg(kind: str, payload: bytes = b"") -> tuple[int, bytes]:
    return ord(kind), payload


def test_rtde_session_negotiates_and_packs_what_the_client_asked_for():
    written = []
    s = rtde.RtdeSession((5, 15, 0, 0), written.append)
    reply = s.handle(*_msg("V", struct.pack(">H", 2)))
    assert reply == rtde.encode(ord("V"), b"\x01")
    assert struct.unpack(">HBIIII", s.handle(*_msg("v")))[2:] == (5, 15, 0, 0)
    # An unknown variable is answered NOT_FOUND (ur-rtde then refuses the recipe by name).
    bad = s.handle(*_msg("O", struct.pack(">d", 500.0) + b"actual_q,no_such_variable,"))
    assert bad[3:] == b"\x01VECTOR6D,NOT_FOUND"
    assert s.outputs is None
    ok = s.handle(*_msg("O", struct.pack(">d", 500.0) + b"timestamp,actual_q,robot_mode,runtime_state,"))
    assert ok[3:] == b"\x01DOUBLE,VECTOR6D,INT32,UINT32"
    # Input recipes get ids 1, 2, 3 in order.
    ids = [s.handle(*_msg("I", names))[3] for names in (b"input_int_register_0,input_double_register_0,",
                                                        b"input_int_register_0,", b"input_int_register_0,input_int_register_1,")]
    assert ids == [1, 2, 3]
    s.handle(*_msg("U", bytes([1]) + struct.pack(">id", 11, 0.25)))
    assert written == [{"input_int_register_0": 11, "input_double_register_0": 0.25}]
    assert s.data({"timestamp": 1.0}) is None  # not started yet
    assert s.handle(*_msg("S")) == rtde.encode(ord("S"), b"\x01")
    pkg = s.data({"timestamp": 1.5, "actual_q": (1, 2, 3, 4, 5, 6), "runtime_state": 2})
    size, kind, rid, t, *rest = struct.unpack(">HBBd6diI", pkg)
    assert (size, kind, rid, t) == (len(pkg), ord("U"), 1, 1.5)
    assert rest == [1, 2, 3, 4, 5, 6, 0, 2]  # robot_mode missing: sent as zero


class _Host:
    def __init__(self):
        self.reference = JointReference(np.zeros(6), JOINT_LOWER, JOINT_UPPER, MAX_JOINT_SPEED)
        self.tcp_offset = np.array([0, 0, 0.15, 0, 0, 0.0])
        self.stops = []

    def zero_ft_sensor(self):
        pass

    def set_payload(self, mass, cog):
        pass

    def trigger_protective_stop(self, reason):
        self.stops.append(reason)


def test_control_script_answers_ready_then_done_as_ur_rtde_expects():
    host = _Host()
    script = ControlScript(host)
    out, regs = {}, {}
    script.start(out)
    assert out["output_int_register_0"] == READY
    # A blocking movej: the program is busy until the reference arrives, then says done.
    regs.update({"input_int_register_0": 1, "input_int_register_1": 0, "input_double_register_0": 0.1,
                 "input_double_register_6": 1.0, "input_double_register_7": 4.0})
    ticks = 0
    while out["output_int_register_0"] != DONE:
        script.tick(regs, out)
        host.reference.advance(0.002)
        ticks += 1
        assert ticks < 1000
    assert host.reference.q[0] == pytest.approx(0.1) and script.counts["movej"] == 1
    # Expected time of the trapezoid: 0.1 rad at 1 rad/s, 4 rad/s^2 -> 0.1 / 1 + 1 / 4 (triangle: 2 sqrt(d/a)).
    assert ticks * 0.002 == pytest.approx(2 * math.sqrt(0.1 / 4.0), abs=0.01)
    regs["input_int_register_0"] = 0
    script.tick(regs, out)
    assert out["output_int_register_0"] == READY
    regs["input_int_register_0"] = 40  # get_tcp_offset: the answer in the output doubles
    script.tick(regs, out)
    assert out["output_int_register_0"] == DONE and out["output_double_register_2"] == 0.15
    regs["input_int_register_0"] = 0
    script.tick(regs, out)
    regs["input_int_register_0"] = 3  # movel: not emulated, so the program stops
    script.tick(regs, out)
    assert not script.running and "command 3 is not emulated" in script.messages[-1]


def test_emulator_settings_travel_as_json_and_are_checked(cfg):
    from hardware.sim.ur_controller import EmulatorSettings
    from tso_app.cell import ur_emulator_settings

    s = ur_emulator_settings(cfg)
    assert EmulatorSettings.from_json(s.to_json()) == s
    assert s.tcp_offset == (0.0, 0.0, cfg.robot.tool_rod_length, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="timestep must divide the 2 ms control cycle"):
        ur_emulator_settings(cfg, timestep=0.003)
    with pytest.raises(ValueError, match="ports must be distinct"):
        ur_emulator_settings(cfg, ports=(30004, 30004, 30003, 30100))


# The servo, offline: the emulator's control cycle fed a fixed stream of servoj points, no
# sockets, no threads, controller time only, so the figures are the same on any machine at
# any load. A smooth 1 s move from home (sin^2, three joints and the wrist), one point per
# 2 ms cycle; and the same points as a loaded network delivers them: none in some cycles,
# several in others (the last one written wins), one per cycle on average.
SERVO_AMPLITUDE = np.array([0.15, -0.1, 0.1, 0.0, 0.0, 0.2])  # rad
SERVO_POINTS = 500
BURSTS = (1, 1, 0, 2, 1, 1, 0, 0, 3, 1, 1, 1, 0, 1, 2, 1, 0, 0, 0, 4, 1, 1)  # packages per cycle, repeated
# deg: the worst joint's distance from the latest point received, at the end of each cycle
# (max, median), as measured; a change of the servo model (its feed-forward, the gains, how
# the reference follows the points, the stream's rate estimate) moves them.
SERVO_FIGURES = {"regular": (0.0720, 0.0420), "bursts": (0.1810, 0.0293)}
SERVO_MARGIN = 0.05  # relative, either way


def _servo_offline(packages_per_cycle) -> tuple[np.ndarray, dict]:
    """Stream the points through a fresh controller's control script, as ur-rtde's servoJ
    writes them (command 11, the joints in double registers 0-5, t in 8); 0.2 s more after
    the last. Returns the points and the controller's cycle log."""
    from hardware.sim.ur_controller.controller import Controller
    from hardware.sim.ur_controller.script import CMD, SERVOJ
    from tso_app.cell import ur_emulator_settings
    from tso_app.config import load_config

    ctl = Controller(ur_emulator_settings(load_config(None)))
    assert ctl.start_program()
    q0 = ctl.arm.q()
    points = np.array([q0 + SERVO_AMPLITUDE * math.sin(math.pi * k / SERVO_POINTS) ** 2
                       for k in range(SERVO_POINTS + 1)])
    ctl.cycle()  # a first cycle without a point: the log counts each cycle's packages from it
    cycle, sent = 0, 0
    while sent < len(points):
        for _ in range(packages_per_cycle(cycle)):
            if sent < len(points):
                q, sent = points[sent], sent + 1
                ctl.write_inputs({CMD: SERVOJ, "input_double_register_8": 0.002,
                                  **{f"input_double_register_{i}": float(v) for i, v in enumerate(q)}})
        ctl.cycle()
        cycle += 1
    for _ in range(100):
        ctl.cycle()
    return points, ctl.log.since(-1.0)


@pytest.mark.parametrize("stream", ["regular", "bursts"])
def test_the_servo_follows_a_point_stream_by_the_pinned_figures(stream):
    per_cycle = (lambda c: 1) if stream == "regular" else (lambda c: BURSTS[c % len(BURSTS)])
    points, raw = _servo_offline(per_cycle)
    log = CycleLog(raw)
    err = np.degrees(np.max(np.abs(log.joints - log.target), axis=1))
    measured = (float(err.max()), float(np.median(err)))
    for name, got, pinned in zip(("max", "median"), measured, SERVO_FIGURES[stream]):
        assert abs(got - pinned) <= SERVO_MARGIN * pinned, \
            f"{stream} stream: {name} error {got:.4f} deg, pinned {pinned:.4f} deg (+-{SERVO_MARGIN:.0%})"
    # The targets were the points, in order (a cycle's overwritten ones skipped), and the arm
    # ends at rest on the last one.
    stream_taken(log, points)
    assert np.array_equal(log.reference[-1], points[-1])
    assert np.max(np.abs(log.joints[-1] - log.target[-1])) < 1e-6
    assert np.max(np.ptp(log.joints[-25:], axis=0)) < 1e-6  # still


# --------------------------------------------------------------------------- the process

@pytest.fixture(scope="module")
def emulator():
    from hardware.sim.ur_controller import start_emulator
    from tso_app.cell import ur_emulator_settings
    from tso_app.config import load_config

    with start_emulator(ur_emulator_settings(load_config(None), unlock_delay_s=0.4)) as emu:
        yield emu


@pytest.fixture
def emu(emulator):
    from hardware.sim.ur_controller.arm import default_scene

    for fault in ("protective_stop", "emergency_stop", "reduced_mode", "remote_off", "drop", "silent"):
        emulator.side.clear(fault)
    s = emulator.settings
    emulator.side.configure(force_limit=s.force_limit, unlock_delay_s=s.unlock_delay_s)
    emulator.side.load_scene(default_scene(), joints=np.asarray(s.home_joints))
    emulator.side.reset_stats()
    return emulator


@pytest.fixture
def receive(emu):
    import rtde_receive

    from ur_helpers import keep_forever

    r = rtde_receive.RTDEReceiveInterface(HOST, 500.0)  # the default recipe: every variable it knows
    yield r
    r.disconnect()
    keep_forever(r)  # its destructor would sleep another 0.5 s


@pytest.fixture
def control(emu):
    import rtde_control

    from ur_helpers import keep_forever

    c = rtde_control.RTDEControlInterface(HOST, 500.0)  # uploads ur-rtde's control script
    yield c
    c.stopScript()
    c.disconnect()
    keep_forever(c)


@pytest.mark.ur_emulator
def test_a_second_emulator_on_the_same_ports_is_refused_in_one_line(emu):
    from hardware.sim.ur_controller import EmulatorPortsBusy, start_emulator

    with pytest.raises(EmulatorPortsBusy, match=r"ports 30004, 29999, 30003, 30100 already in use on 127\.0\.0\.1") as e:
        start_emulator(emu.settings)
    assert "\n" not in str(e.value)
    emu.side.ping()  # the first one is untouched


@pytest.mark.ur_emulator
def test_the_default_receive_recipe_streams_the_twin_in_real_time(receive, emu):
    q = np.array(receive.getActualQ())
    assert np.allclose(q, emu.settings.home_joints, atol=1e-6)
    assert receive.getSafetyMode() == 1 and receive.getRobotMode() == 7 and not receive.isProtectiveStopped()
    T_tcp = fk_dh(q)
    tcp = np.array(receive.getActualTCPPose())
    assert np.allclose(tcp[:3], T_tcp[:3, 3] + 0.15 * T_tcp[:3, 2], atol=1e-6)  # the TCP is the rod's tip
    assert receive.getPayload() == pytest.approx(emu.settings.payload_mass)
    # Controller time keeps wall time, within the loop's counted lateness (ur_helpers.clock_slack:
    # it falls behind, then catches up); and the stream carries it to the client.
    w0 = time.monotonic()
    c0 = emu.side.state()["time"]
    w1 = time.monotonic()
    time.sleep(0.5)
    w2 = time.monotonic()
    c1 = emu.side.state()["time"]
    w3 = time.monotonic()
    st = emu.side.state()
    assert (w2 - w1) - clock_slack(st) <= c1 - c0 <= (w3 - w0) + clock_slack(st)
    wait_for(lambda: receive.getTimestamp() >= c1, timeout=5.0)


@pytest.mark.ur_emulator
def test_movej_blocking_and_async_with_stopj(control, receive, emu):
    from hardware.sim.ur_controller.script import MOVEJ, STOPJ

    q0 = np.array(receive.getActualQ())
    q1 = q0 + np.array([0.2, 0, 0, 0, 0, 0])
    t0, w0 = emu.side.state()["time"], time.monotonic()
    assert control.moveJ(list(q1), 1.0, 2.0) is True
    wall = time.monotonic() - w0
    assert np.allclose(receive.getActualQ(), q1, atol=2e-4)  # blocking: it returned there
    # 0.2 rad at 1 rad/s, 2 rad/s^2: a triangle, 2 sqrt(0.2 / 2) s, counted in cycles from the
    # one that took the movej to the one the reference arrived in.
    log = CycleLog.since(emu, t0)
    start = log.first(MOVEJ)
    arrived = start + int(np.argmax(np.all(log.reference[start:] == q1, axis=1)))
    assert np.all(log.reference[arrived] == q1)
    expected = 2 * math.sqrt(0.2 / 2.0)
    assert log.time[arrived] - log.time[start] == pytest.approx(expected, abs=0.0021)
    assert wall >= expected - clock_slack(emu.side.state())  # it waited for the motion
    # Async back to q0, slowly (0.2 rad at 0.1 rad/s: 2.1 s); stopped once it has moved
    # 0.05 rad, whatever the host's pace: at rest on the way, after the stop's deceleration.
    t1 = emu.side.state()["time"]
    assert control.moveJ(list(q0), 0.1, 1.0, True) is True  # async: returns at once
    wait_for(lambda: receive.getActualQ()[0] < q1[0] - 0.05, timeout=10.0)
    control.stopJ(4.0)
    t_stop = emu.side.state()["time"]
    wait_for(lambda: emu.side.state()["time"] > t_stop + 0.3)
    log = CycleLog.since(emu, t1)
    stop = log.first(STOPJ)
    v = abs(log.reference[stop - 1, 0] - log.reference[stop - 2, 0]) / 0.002
    assert v == pytest.approx(0.1, abs=1e-6)  # at cruise speed when the stop came
    q_rest = log.joints[-1]
    assert q0[0] + 0.02 < q_rest[0] < q1[0] - 0.05
    # The reference decelerates at 4 rad/s^2 to rest: v^2 / 2a further, within a cycle's travel.
    assert log.reference[stop - 1, 0] - log.reference[-1, 0] == pytest.approx(v * v / 8.0, abs=v * 0.002)
    assert np.max(np.ptp(log.joints[-25:], axis=0)) < 1e-6
    assert np.allclose(receive.getActualQ(), q_rest, atol=2e-4)


@pytest.mark.ur_emulator
def test_speedj_then_speed_stop(control, receive, emu):
    from hardware.sim.ur_controller.script import SPEED_STOP, SPEEDJ

    q0 = np.array(receive.getActualQ())
    t0 = emu.side.state()["time"]
    assert control.speedJ([0.0, 0.0, 0.0, 0.0, 0.0, 0.3], 3.0, 0.002) is True
    wait_for(lambda: receive.getActualQ()[5] - q0[5] > 0.1, timeout=10.0)
    assert control.speedStop(10.0) is True
    t_stop = emu.side.state()["time"]
    wait_for(lambda: emu.side.state()["time"] > t_stop + 0.2)
    log = CycleLog.since(emu, t0)
    # In controller time: 0.3 rad/s from the cycle that took speedj to the one that took
    # speed_stop, less the ramp up (0.3^2 / 2*3) and plus the ramp down (0.3^2 / 2*10).
    t_on = log.time[log.first(SPEEDJ)]
    t_off = log.time[log.first(SPEED_STOP)]
    assert t_off - t_on > 0.1  # past the ramp up
    expected = 0.3 * (t_off - t_on) - 0.3 ** 2 / 6.0 + 0.3 ** 2 / 20.0
    moved = log.joints[-1, 5] - q0[5]
    assert moved == pytest.approx(expected, abs=3 * 0.3 * 0.002)
    assert np.max(np.ptp(log.joints[-25:], axis=0)) < 1e-6


@pytest.mark.ur_emulator
def test_a_servoj_stream_through_ur_rtde_is_taken_point_by_point(control, receive, emu):
    """Through the real client, judged in the cycle log: every point reaches the servos in
    order (a point is skipped only where later ones overwrote it in the same cycle), the
    stream spans its duration in controller time, and after servoStop the arm is at rest on
    the last point. How closely the servos follow is the offline test's (above): on a loaded
    host the points arrive unevenly and the servos' answer says nothing more."""
    from hardware.sim.ur_controller.script import SERVO_STOP, SERVOJ

    q0 = np.array(receive.getActualQ())
    t0, w0 = emu.side.state()["time"], time.monotonic()
    sent = np.array([q0 + SERVO_AMPLITUDE * math.sin(math.pi * k / SERVO_POINTS) ** 2 for k in range(SERVO_POINTS + 1)])
    for q in sent:
        t = control.initPeriod()
        assert control.servoJ(list(q), 0.0, 0.0, 0.002, 0.1, 300) is True
        control.waitPeriod(t)
    wall = time.monotonic() - w0
    assert control.servoStop(10.0) is True
    t_stopped = emu.side.state()["time"]
    wait_for(lambda: emu.side.state()["time"] > t_stopped + 0.3)
    st = emu.side.state()
    log = CycleLog.since(emu, t0)
    idx = stream_taken(log, sent, to_the_end=False)
    stop = log.first(SERVO_STOP)
    assert idx[-1] >= len(sent) - log.new_packages[stop]  # the servoStop overwrote those that came with it
    servo = np.nonzero(log.command == SERVOJ)[0]
    span = log.time[servo[-1]] - log.time[servo[0]]
    assert (len(sent) - 1) * 0.002 - clock_slack(st) - 0.002 * log.new_packages[stop] <= span <= wall + clock_slack(st)
    assert log.time[-1] > log.time[stop] + 0.25
    assert np.max(np.ptp(log.joints[-25:], axis=0)) < 1e-6
    assert np.max(np.abs(log.joints[-1] - log.target[servo[-1]])) < math.radians(0.01)


@pytest.mark.ur_emulator
def test_a_command_the_emulator_does_not_carry_out_stops_the_program(control, emu):
    pose = [0.3, 0.0, 0.3, 0.0, math.pi, 0.0]
    assert control.moveL(pose, 0.1, 0.5) is False  # not emulated: nothing moved, the client is told
    st = emu.side.state()
    assert not st["program_running"] and "command 3 is not emulated" in st["messages"][-1]
    assert control.reuploadScript() is True
    wait_for(control.isProgramRunning)


@pytest.mark.ur_emulator
def test_dashboard_through_ur_rtde(emu):
    import dashboard_client

    d = dashboard_client.DashboardClient(HOST)
    d.connect(1000)
    try:
        assert d.polyscopeVersion() == "5.15.0.0"
        assert d.getSerialNumber() == emu.settings.serial_number
        assert d.isInRemoteControl() is True
        assert "NORMAL" in d.safetymode()
        emu.side.inject("protective_stop")
        with pytest.raises(RuntimeError, match="Cannot unlock protective stop until 5s"):
            d.unlockProtectiveStop()
        time.sleep(emu.settings.unlock_delay_s + 0.05)
        d.unlockProtectiveStop()
        d.closeSafetyPopup()
        assert "NORMAL" in d.safetymode()
        emu.side.inject("remote_off")
        assert d.isInRemoteControl() is False
    finally:
        d.disconnect()


@pytest.mark.ur_emulator
def test_tcp_force_and_protective_stop_from_the_rod_on_the_table(receive, emu):
    """The rod's tip held 0.5 mm into the table: the TCP force says the table pushes it up; a
    protective stop follows as soon as the controller's limit is below that force."""
    from tso_app.config import load_config

    emu.side.configure(force_limit=1000.0)
    q_press, _ = descent(load_config(None), depth=0.0, start_height=0.005 - 0.0005, duration=1.0)
    emu.side.set_joints(q_press)
    time.sleep(0.3)  # the servos settle against the table
    f = np.mean([receive.getActualTCPForce() for _ in range(20) if time.sleep(0.004) is None], axis=0)
    # Up, along the base z (the table is level), tens of newtons for half a millimetre; about
    # the TCP (the fingertip centre) the contact 5 mm below it has almost no moment.
    assert 30.0 < f[2] < 100.0 and np.linalg.norm(f[:2]) < 0.2 * f[2]
    assert np.linalg.norm(f[3:]) < 0.5
    assert not receive.isProtectiveStopped()
    emu.side.configure(force_limit=10.0)
    wait_for(receive.isProtectiveStopped)
    assert receive.getSafetyMode() == 3
    assert "N contact between fingertip and table_top (limit 10 N)" in emu.side.state()["reason"]


@pytest.mark.ur_emulator
def test_emergency_stop_and_reduced_mode_as_ur_rtde_reads_them(receive, emu):
    emu.side.inject("emergency_stop")
    wait_for(receive.isEmergencyStopped)
    assert receive.getSafetyMode() == 7 and receive.getRobotMode() == 3 and receive.getRuntimeState() == 1
    emu.side.clear("emergency_stop")
    wait_for(lambda: receive.getSafetyMode() == 1)
    assert receive.getRobotMode() == 7 and not receive.isEmergencyStopped()
    emu.side.inject("reduced_mode")
    wait_for(lambda: receive.getSafetyMode() == 2)
    assert receive.getSafetyStatusBits() == 0b10


@pytest.mark.ur_emulator
def test_drop_closes_the_ports_and_silent_accepts_without_answering(emu):
    from hardware.ur5e.probe import ProbeFailed, probe_controller

    def refused(port: int) -> bool:
        try:
            socket.create_connection((HOST, port), timeout=0.5).close()
        except OSError:
            return True
        return False

    ports = (29999, 30004)  # the two the probe asks: each server reopens on its own loop
    emu.side.inject("drop")
    wait_for(lambda: all(refused(p) for p in ports), timeout=5.0)  # closed within the accept loops' 0.1 s poll
    emu.side.ping()  # the side channel stays up
    emu.side.clear("drop")
    wait_for(lambda: not any(refused(p) for p in ports), timeout=5.0)
    probe_controller(HOST, time.monotonic() + 1.0)
    emu.side.inject("silent")
    t0 = time.monotonic()
    with pytest.raises(ProbeFailed, match="accepted the connection but did not answer"):
        probe_controller(HOST, time.monotonic() + 0.5)
    assert time.monotonic() - t0 < 0.8
    emu.side.clear("silent")
    probe_controller(HOST, time.monotonic() + 1.0)


@pytest.mark.ur_emulator
def test_local_control_ignores_uploaded_programs(emu):
    emu.side.inject("remote_off")
    with socket.create_connection((HOST, 30003), timeout=1.0) as s:
        s.sendall(b"def rtde_control():\n  textmsg(\"hello\")\nend\n")
        wait_for(lambda: any("local control" in m for m in emu.side.state()["messages"]))
    assert not emu.side.state()["program_running"]


@pytest.mark.ur_emulator
def test_side_channel_loads_a_scene_and_its_state_mirrors_the_world(emu):
    from hardware.sim.cell import CellSpec
    from hardware.sim.scene import ObjectSpec, SceneSpec, yaw_quat
    from hardware.sim.ur_controller import mirror_world
    from hardware.sim.world import TwinWorld, WorldOptions
    from hardware.ur5e.model import ArmSpec

    s = emu.settings
    scene = SceneSpec("custom", 7, [
        ObjectSpec("target", (0.015, 0.01, 0.01), (0.05, 0.02, 0.01), yaw_quat(0.3), True, (0.9, 0.1, 0.1, 1)),
        ObjectSpec("obs_0", (0.02, 0.02, 0.015), (-0.08, 0.05, 0.015), yaw_quat(-0.5)),
    ])
    q = np.asarray(s.home_joints) + np.radians([10, 0, 0, 0, 0, 0])
    emu.side.load_scene(scene, joints=q)
    assert emu.side.scene().objects[1].half_size == (0.02, 0.02, 0.015)
    time.sleep(0.3)  # the boxes settle on the table
    st = emu.side.state()
    assert (st["scene_env"], st["scene_seed"]) == ("custom", 7)
    assert np.allclose(st["joints"], q, atol=1e-4)
    for o in scene.objects:
        T = np.array(st["objects"][o.name]["T_table_object"])
        assert np.allclose(T[:3, 3], o.pos, atol=2e-3)
    # Another process's world, built from the same scene, put in the emulator's state.
    cell = CellSpec(T_base_table=np.asarray(s.T_base_table), size_x=s.table_size[0], size_y=s.table_size[1],
                    walls=s.walls)
    world = TwinWorld(scene, cell, WorldOptions(mode="arm", arm_spec=ArmSpec(rod_length=s.rod_length),
                                                home_joints=np.asarray(s.home_joints)))
    mirror_world(world, st)
    for o in scene.objects:
        assert np.allclose(world.object_pose(o.name), st["objects"][o.name]["T_table_object"], atol=1e-9)
    assert np.allclose(fk_dh(np.array(st["joints"])), st["T_base_flange"], atol=1e-9)
    json.dumps(st)  # plain JSON all the way


# --------------------------------------------------------------------------- the RTDE watchdog

def _kicking(control, every_s: float):
    """A thread kicking the watchdog every ``every_s`` until the returned event is set."""
    import threading

    stop = threading.Event()

    def run():
        while not stop.wait(every_s):
            control.kickWatchdog()

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return stop, t


@pytest.mark.ur_emulator
def test_the_rtde_watchdog_stops_the_program_one_period_after_the_last_update(control, receive, emu):
    """ur-rtde's setWatchdog (command 35: rtde_set_watchdog("input_int_register_0", f, "stop")).
    Kicked, the program plays on; then a speedj and nothing more: the program stops one
    watchdog period (counted in on-time cycles) after the last input package, the arm comes to
    rest, the watchdog is gone with the program, and a second RTDE client reads it all."""
    import rtde_receive

    from hardware.sim.ur_controller.settings import CONTROL_PERIOD_S as P
    from hardware.ur5e.codes import RuntimeState
    from ur_helpers import keep_forever

    f = 10.0
    other = rtde_receive.RTDEReceiveInterface(HOST, 100.0, ["timestamp", "actual_qd", "runtime_state"])
    try:
        t0 = emu.side.state()["time"]
        assert control.setWatchdog(f) is True
        assert emu.side.state()["watchdog"]["armed"] == {
            "input_int_register_0": {"min_frequency": f, "action": "stop", "silent_s": pytest.approx(0.0, abs=0.05)}}
        stop, kicker = _kicking(control, 0.01)  # ten times the watchdog's rate
        t_kicked = emu.side.state()["time"] + 1.0
        wait_for(lambda: emu.side.state()["time"] > t_kicked, timeout=10.0)
        stop.set()
        kicker.join()
        st = emu.side.state()
        assert st["program_running"] and st["watchdog"]["stops"] == 0  # kicked: it plays on
        assert control.speedJ([0.3, 0.0, 0.0, 0.0, 0.0, 0.0], 3.0, 0.002) is True  # and then nothing
        wait_for(lambda: not emu.side.state()["program_running"], timeout=5.0)
        wait_for(lambda: emu.side.state()["reference_mode"] == "hold", timeout=2.0)
        st = emu.side.state()
        log = CycleLog.since(emu, t0)
        i_stop = int(np.nonzero(~log.running)[0][0])
        i_last = int(np.nonzero(log.new_packages[:i_stop + 1])[0][-1])  # the last input package before it
        assert log.command[i_last] == 9  # the speedj's
        # One watchdog period after the last update, plus at most one cycle, in the time the
        # watchdog counts: a period per cycle, less where the loop ran cycles back to back to
        # catch up after a stall (by design: see the next test). In controller time at least
        # the period; exactly it and a cycle on a quiet host.
        counted = np.minimum(log.wall_s[i_last:i_stop + 1], P)
        assert 1.0 / f < np.sum(counted) <= 1.0 / f + P + 1e-9, np.sum(counted)
        assert log.time[i_stop] - log.time[i_last] >= 1.0 / f - 1e-9
        catching_up = P * len(counted) - np.sum(counted)
        assert log.time[i_stop] - log.time[i_last] <= 1.0 / f + P + catching_up + 1e-9
        assert st["watchdog"]["stops"] == 1 and st["watchdog"]["armed"] == {}  # removed with the program
        assert "RTDE watchdog" in st["messages"][-1] and "input_int_register_0" in st["messages"][-1]
        # The arm was moving at the stop and came to rest (stopped at 10 rad/s^2: 0.03 s).
        v = np.diff(log.joints[:, 0]) / P
        assert v[i_stop - 2] > 0.25 and np.all(np.abs(v[i_stop + int(0.05 / P):]) < 1e-6)
        # The second client saw it: not playing, at rest (the twin's joints settle to well
        # under 0.5 deg/s), in controller time after the stop.
        assert other.getRuntimeState() == RuntimeState.STOPPED and other.getTimestamp() >= log.time[i_stop]
        wait_for(lambda: np.max(np.abs(other.getActualQd())) < math.radians(0.5), timeout=2.0)
        assert receive.getRuntimeState() == RuntimeState.STOPPED  # the first one still reads too
    finally:
        other.disconnect()
        keep_forever(other)


@pytest.mark.ur_emulator
def test_a_late_emulator_loop_does_not_trip_the_watchdog(control, emu):
    """The emulator frozen (SIGSTOP) for 0.4 s, three times, while the client kicks at twice
    the watchdog's rate: its loop then runs the missed cycles back to back, with no chance
    for a package to come in between; those are not counted, so the program plays on."""
    import os
    import signal

    assert control.setWatchdog(10.0) is True
    stop, kicker = _kicking(control, 0.05)
    try:
        for _ in range(3):
            time.sleep(0.3)
            os.kill(emu.process.pid, signal.SIGSTOP)
            time.sleep(0.4)
            os.kill(emu.process.pid, signal.SIGCONT)
        time.sleep(0.5)
        st = emu.side.state()
    finally:
        stop.set()
        kicker.join()
    assert st["watchdog"]["stops"] == 0 and st["program_running"], st["messages"]
    assert st["watchdog"]["uncounted_s"] >= 3 * 0.1  # it stalled, and the stalls were not counted
