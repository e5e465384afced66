"""UR5eRobot: the real UR5e behind ``hardware.interfaces.Robot``, over ur-rtde 1.6.5.

Three ur-rtde objects: ``DashboardClient`` (remote-control check, unlock), ``RTDEReceiveInterface``
(joints, force, modes; read every servo cycle) and ``RTDEControlInterface`` (uploads ur-rtde's
control script and streams servoJ). Safety contract:

- ``connect`` never blocks past ``connect_timeout_s``: the controller is probed with plain
  sockets first (``probe``), because ur-rtde's constructors block forever on a host that
  accepts and never answers. A controller in Local Control is refused.
- At connect the controller's TCP offset and payload are compared with the push rod's; on a
  mismatch ``execute`` refuses (MotionRefused) and ``status`` reports a fault.
- ``execute`` refuses before moving (MotionRefused, nothing sent) a trajectory that
  ``hardware.preconditions.trajectory_problems`` rejects (limits, start = measured joints), and
  refuses to start unless the safety mode is normal, the arm is powered with brakes released,
  the control script runs and the tool check passed.
- While moving it watches, every cycle: the link (both RTDE connections, and the controller's
  timestamp advancing), emergency stop, protective stop, safety and robot mode, the control
  script, the TCP force (above ``push_force_limit`` during the contact segments, where the
  fingertip is meant to push objects, and above ``contact_force_limit`` anywhere else, it
  triggers a protective stop on the controller), and how far the arm trails the stream. On any of
  them it stops the arm and raises ProtectiveStop / EmergencyStop / RobotDisconnected with
  one line saying what to do.
- A protective stop is only released by ``unlock_protective_stop(confirm=True)``.
- The RTDE watchdog is armed whenever the control script starts (``setWatchdog`` at
  ``watchdog_hz``) and fed by the servo stream and, between motions, by a kicker that runs
  only while the app's main loop checks in (``hardware.ur5e.watchdog``). A script the watchdog
  stopped between motions is restarted by the next motion (``last_watchdog_stop`` says so); a
  watchdog stop during a motion is a fault.
- Every ur-rtde call has a deadline (``deadline.DeadlineCaller``) and every return value is
  checked: the library prints its errors and returns False or stale values.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from typing import Any, NamedTuple

import numpy as np

from hardware import liveness
from hardware.errors import EmergencyStop, HardwareFault, MotionRefused, ProtectiveStop, RobotDisconnected
from hardware.preconditions import trajectory_problems
from hardware.types import FORCE_WINDOW_S, GuardStop, JointTrajectory, RobotMode, RobotStatus
from hardware.ur5e.codes import (
    EMERGENCY_STOP_MODES,
    ControllerRobotMode,
    RuntimeState,
    SafetyMode,
    robot_mode_name,
    safety_mode_name,
)
from hardware.ur5e.deadline import CallTimedOut, DeadlineCaller, keep_forever, track_stuck
from hardware.ur5e.dh import JOINT_NAMES, fk_dh
from hardware.ur5e.library import UrRtde, load_ur_rtde
from hardware.ur5e.pose import rotation_angle_between
from hardware.ur5e.probe import ProbeFailed, probe_dashboard, probe_rtde
from hardware.ur5e.servo import ServoStream, servo_stream
from hardware.ur5e.settings import UR5eSettings
from hardware.ur5e.watchdog import WatchdogFeeder, WatchdogStop

# servoJ: how far ahead the controller smooths (s) and its position gain; the common choice
# for 500 Hz streaming (ur-rtde allows 0.03-0.2 s and 100-2000). speed/acceleration are unused.
SERVO_LOOKAHEAD_S = 0.1
SERVO_GAIN = 300.0
# Deceleration of the stops, rad/s^2 (leading joint).
STOP_DECELERATION = 10.0
# Deadlines. A read or a real-time command returns at once on a healthy link; blocking
# commands (stops, getTCPOffset) take a motion's end or a round trip of the control script.
CALL_TIMEOUT_S = 1.0
CYCLE_TIMEOUT_S = 0.5
COMMAND_TIMEOUT_S = 5.0
PROGRAM_START_TIMEOUT_S = 8.0  # ur-rtde waits 5 s for its script to run, then throws
DISCONNECT_TIMEOUT_S = 3.0  # all three disconnects, one after the other; each sleeps 0.5 s
# The controller's timestamp not advancing this long means the data stream stopped. Not
# shorter: a busy host PC (or this test machine) can stall a process for ~0.1 s.
STALE_DATA_S = 0.25
REFUSAL_EXPLAIN_S = 0.25  # s: how long a refused servoJ waits for the controller data to say why
# After the last point: keep streaming it until the arm is there and still, at most this long.
SETTLE_TIMEOUT_S = 1.5
SETTLE_TOLERANCE = math.radians(0.05)
SETTLE_SPEED = math.radians(0.5)  # rad/s
# The arm trailing its servo target by more than this is blocked or slowed (speed slider).
FOLLOWING_ERROR_LIMIT = math.radians(15.0)
# The controller refuses an unlock for 5 s after a protective stop; keep asking this long.
UNLOCK_RETRY_S = 7.0
UNLOCK_POLL_S = 0.25
# What the receive interface subscribes to (all the driver reads, nothing more).
RECEIVE_VARIABLES = (
    "timestamp", "actual_q", "actual_qd", "actual_TCP_pose", "actual_TCP_force", "robot_mode", "safety_mode",
    "safety_status_bits", "robot_status_bits", "runtime_state", "payload",
)


class ControllerState(NamedTuple):
    """One reading of the controller (through the receive and control interfaces)."""

    receive_connected: bool
    control_connected: bool
    timestamp: float
    q: np.ndarray
    qd: np.ndarray
    tcp_force: np.ndarray  # [Fx, Fy, Fz, Tx, Ty, Tz], base frame
    safety_mode: int
    robot_mode: int
    protective_stop: bool
    emergency_stop: bool
    runtime_state: int

    @property
    def force(self) -> float:
        return float(np.linalg.norm(self.tcp_force[:3]))

    @property
    def program_running(self) -> bool:
        return self.runtime_state == RuntimeState.PLAYING


class ExecutionReport(NamedTuple):
    """How the last ``execute`` went (measured, for records and tests)."""

    cycles: int  # servo points sent (stream + settling)
    duration_s: float  # wall time of the stream and the settling
    late_cycles: int  # cycles that took longer than one period
    max_cycle_s: float
    max_following_error: float  # rad, measured joints vs the point sent one lookahead earlier
    max_tracking_error: float  # rad, measured joints vs the point sent the cycle before
    max_force: float  # N at the TCP, whole motion
    max_contact_force: float  # N at the TCP during the contact segments
    settle_s: float
    final_error: float  # rad, measured final joints vs the trajectory's last point


def _vec(value: Any, n: int, what: str) -> np.ndarray:
    """A library vector, checked: n finite numbers."""
    try:
        v = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise RobotDisconnected(f"UR5e: {what} returned {value!r}, not {n} numbers") from None
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise RobotDisconnected(f"UR5e: {what} returned {value!r}, not {n} finite numbers")
    return v


class CheckReport(NamedTuple):
    """What ``check_report`` found: lines for a person, and whether execute() would start."""

    lines: list[str]
    ready: bool


def _disconnect_quietly(obj) -> None:
    try:
        obj.disconnect()
    except Exception:  # noqa: BLE001 - closing a link that may already be gone
        pass


def _fmt(v) -> str:
    return "[" + ", ".join(f"{x:.4f}" for x in v) + "]"


class UR5eRobot:
    def __init__(self, settings: UR5eSettings):
        if not isinstance(settings, UR5eSettings):
            raise TypeError(f"UR5eRobot takes UR5eSettings, got {type(settings).__name__}")
        self.settings = settings
        self._lib: UrRtde | None = None
        self._calls: DeadlineCaller | None = None
        self._dash = self._recv = self._ctrl = None
        self._connected = False
        self._moving = False
        self._tool_problem: str | None = None
        self._latched: HardwareFault | None = None  # a stop the driver raised, until unlocked
        self._stop_requested = threading.Event()  # stop() from another thread during execute()
        self._message = ""
        self.polyscope_version = ""
        self.serial_number = ""
        self.last_execution: ExecutionReport | None = None
        self.last_guard_stop: GuardStop | None = None  # how the last execute() ended a push early
        # the RTDE watchdog had stopped the control script before the last execute(), which restarted it
        self.last_watchdog_stop: WatchdogStop | None = None
        self._watchdog = WatchdogFeeder(settings.watchdog_hz, self._kick_watchdog, self._program_running,
                                        lambda: not self._moving and self._ctrl is not None, f"ur5e-{settings.host}")

    @property
    def host(self) -> str:
        return self.settings.host

    # ---- library calls -------------------------------------------------------------------
    def _call(self, fn, *args, timeout: float = CALL_TIMEOUT_S, what: str = "", raw: bool = False) -> Any:
        """A ur-rtde call with its deadline. An overrun is a lost link (RobotDisconnected); so is
        a library error, unless ``raw`` (then the library's exception comes through)."""
        what = what or getattr(fn, "__name__", "ur-rtde call")
        if self._calls is None:
            raise RobotDisconnected(f"UR5e at {self.host}: not connected (call connect first)")
        try:
            return self._calls.call(fn, *args, timeout=timeout, what=what)
        except CallTimedOut as e:
            self._lose_link(f"ur-rtde {e}")
            raise RobotDisconnected(f"UR5e at {self.host}: ur-rtde {e}: the controller stopped answering; "
                                    f"check the network cable and the controller, then connect again") from None
        except HardwareFault:
            raise
        except Exception as e:  # noqa: BLE001 - ur-rtde raises RuntimeError and friends for everything
            if raw:
                raise
            raise RobotDisconnected(f"UR5e at {self.host}: {what} failed ({type(e).__name__}: {e}): check the "
                                    f"controller and the network, then connect again") from None

    def _lose_link(self, why: str) -> None:
        """The worker is stuck in the library: disconnect the objects in the background (so
        their threads stop retrying), without waiting, and forget them (never freed)."""
        self._watchdog.stop(wait_s=0.0)  # the worker is stuck: a kick could not end anyway
        objects = [o for o in (self._ctrl, self._recv, self._dash) if o is not None]
        for o in objects:
            t = threading.Thread(target=_disconnect_quietly, args=(o,), daemon=True, name="ur5e-disconnect")
            t.start()
            track_stuck(t)
        keep_forever(*objects)
        self._dash = self._recv = self._ctrl = None
        self._calls = None
        self._connected = False
        self._moving = False
        self._watchdog.disarmed()
        self._message = why

    # ---- connect / disconnect --------------------------------------------------------------
    def connect(self) -> None:
        """Connect to the controller within ``connect_timeout_s``; RobotDisconnected (one line
        naming the address and what to check) if it cannot be reached or is in Local Control.
        Connecting while a protective stop is active succeeds; execute() then refuses until
        ``unlock_protective_stop``."""
        if self._connected:
            return
        self._lib = load_ur_rtde()
        s = self.settings
        deadline = time.monotonic() + s.connect_timeout_s
        self._probe(deadline, "dashboard")
        self._calls = DeadlineCaller(f"ur5e-{self.host}")
        try:
            self._dash = self._call(self._open_dashboard, max(int(self._left(deadline) * 1000), 1),
                                    timeout=self._left(deadline) + CALL_TIMEOUT_S, what="DashboardClient.connect")
            remote = self._call(self._dash.isInRemoteControl, what="DashboardClient.isInRemoteControl")
            if remote is not True:
                raise RobotDisconnected(
                    f"UR5e at {self.host} is in Local Control: switch the teach pendant to Remote Control "
                    f"(top right of the screen), then connect again")
            self.polyscope_version = str(self._call(self._dash.polyscopeVersion, what="DashboardClient.polyscopeVersion"))
            self._probe(deadline, "rtde")
            self._recv = self._call(self._lib.rtde_receive.RTDEReceiveInterface, self.host, s.rtde_frequency_hz,
                                    list(RECEIVE_VARIABLES), timeout=self._left(deadline) + CALL_TIMEOUT_S,
                                    what="RTDEReceiveInterface")
            self._connected = True
            self._message = ""
            st = self._state()
            if st.emergency_stop or st.protective_stop or st.safety_mode != SafetyMode.NORMAL:
                self._message = (f"connected; the controller is in {safety_mode_name(st.safety_mode)}: the control "
                                 f"script starts after unlock_protective_stop")
            elif st.robot_mode != ControllerRobotMode.RUNNING:
                self._message = (f"connected; the arm is {robot_mode_name(st.robot_mode)}: power it on and release "
                                 f"the brakes on the teach pendant, then connect again")
            else:
                self._open_control(max(deadline, time.monotonic() + PROGRAM_START_TIMEOUT_S))
        except BaseException:
            self._close_quietly()
            raise

    def _left(self, deadline: float) -> float:
        return max(deadline - time.monotonic(), 0.05)

    def _probe(self, deadline: float, which: str) -> None:
        try:
            if which == "dashboard":
                probe_dashboard(self.host, deadline)
            else:
                probe_rtde(self.host, deadline)
        except ProbeFailed as e:
            raise RobotDisconnected(
                f"cannot reach the UR5e controller at {self.host} within {self.settings.connect_timeout_s:g} s: "
                f"{e.service} (port {e.port}) {e.detail}: check that the robot is on and in Remote Control mode, "
                f"the IP address ({self.host}) and the network cable") from None

    def _open_dashboard(self, timeout_ms: int):
        dash = self._lib.dashboard_client.DashboardClient(self.host)
        dash.connect(timeout_ms)
        if not dash.isConnected():
            raise RuntimeError("the dashboard client did not connect")
        return dash

    def _open_control(self, deadline: float) -> None:
        """Create the control interface (it uploads and starts ur-rtde's control script),
        then check the controller's tool settings against the push rod."""
        self._probe(time.monotonic() + self.settings.connect_timeout_s, "rtde")
        self._ctrl = self._call(self._lib.rtde_control.RTDEControlInterface, self.host, self.settings.rtde_frequency_hz,
                                timeout=self._left(deadline) + CALL_TIMEOUT_S, what="RTDEControlInterface")
        if self._call(self._ctrl.isProgramRunning, what="RTDEControlInterface.isProgramRunning") is not True:
            raise RobotDisconnected(f"UR5e at {self.host}: ur-rtde's control script did not start on the controller: "
                                    f"check Remote Control mode and that no other program is running")
        self._arm_watchdog()
        self._check_tool()

    def _arm_watchdog(self) -> None:
        """The RTDE watchdog on the script just started: the controller stops it when this
        process sends nothing for 1 / watchdog_hz (its default action, "stop")."""
        hz = self.settings.watchdog_hz
        if self._call(self._ctrl.setWatchdog, hz, timeout=COMMAND_TIMEOUT_S, what="setWatchdog") is not True:
            raise RobotDisconnected(f"UR5e at {self.host}: the controller refused to arm the RTDE watchdog "
                                    f"(setWatchdog {hz:g} Hz; {self._why_refused()}); connect again")
        self._watchdog.armed()
        self._watchdog.start()

    def _kick_watchdog(self) -> bool:
        """Runs on the kicker's thread, between motions while the main loop checks in. The
        deadline is a command's: the kick waits its turn behind the main thread's calls (and,
        on a loaded host, for the GIL), and an overrun would end the link."""
        return self._call(self._ctrl.kickWatchdog, timeout=COMMAND_TIMEOUT_S, what="kickWatchdog")

    def _program_running(self) -> bool:
        return self._call(self._ctrl.isProgramRunning, timeout=COMMAND_TIMEOUT_S, what="isProgramRunning")

    def _check_tool(self) -> None:
        """The controller's TCP and payload must be the push rod's (within the tolerances)."""
        s = self.settings
        tcp = _vec(self._call(self._ctrl.getTCPOffset, timeout=COMMAND_TIMEOUT_S, what="getTCPOffset"), 6,
                   "getTCPOffset")
        payload = float(_vec([self._call(self._recv.getPayload, what="getPayload")], 1, "getPayload")[0])
        problems = []
        dpos = float(np.linalg.norm(tcp[:3] - np.asarray(s.tcp_offset[:3])))
        drot = rotation_angle_between(tcp, s.tcp_offset)
        if dpos > s.tcp_tolerance or drot > s.tcp_rotation_tolerance:
            problems.append(f"TCP offset is {_fmt(tcp)}, the push rod needs {_fmt(s.tcp_offset)} "
                            f"({dpos * 1000:.1f} mm / {math.degrees(drot):.2f} deg off; tolerance "
                            f"{s.tcp_tolerance * 1000:.1f} mm / {math.degrees(s.tcp_rotation_tolerance):.2f} deg)")
        if abs(payload - s.payload_mass) > s.payload_tolerance:
            problems.append(f"payload is {payload:.3f} kg, the push rod and camera need {s.payload_mass:.3f} kg "
                            f"(tolerance {s.payload_tolerance:.3f} kg)")
        self._tool_problem = None
        if problems:
            self._tool_problem = ("the controller's tool settings do not match the push rod: " + "; ".join(problems) +
                                  ": set TCP and payload on the teach pendant (Installation > General), then connect again")

    def disconnect(self) -> None:
        """Stop, end the control script, close every connection. Safe to call twice."""
        if not self._connected and self._calls is None:
            return
        self.stop()
        if self._ctrl is not None and self._calls is not None and self._calls.wedged is None:
            try:
                self._call(self._ctrl.stopScript, timeout=COMMAND_TIMEOUT_S, what="stopScript")
            except HardwareFault:
                pass
        self._close_quietly()
        self._message = ""

    def _close_quietly(self) -> None:
        """Disconnect every ur-rtde object, one after the other in one thread (disconnects
        running side by side crashed the process in ur-rtde now and then: a segmentation
        fault), the whole bounded. The objects are then never freed: their C++ destructors
        disconnect again, sleeping 0.5 s with the GIL held (and one whose disconnect did not
        return would hang the interpreter at exit)."""
        # No kick may run beside the disconnects (ur-rtde used from two threads at once crashes).
        self._watchdog.stop(wait_s=COMMAND_TIMEOUT_S)
        objects = [o for o in (self._ctrl, self._recv, self._dash) if o is not None]

        def disconnect_all():
            for o in objects:
                _disconnect_quietly(o)

        t = threading.Thread(target=disconnect_all, daemon=True, name="ur5e-disconnect")
        t.start()
        t.join(DISCONNECT_TIMEOUT_S)
        if t.is_alive():
            track_stuck(t)
        keep_forever(*objects)
        if self._calls is not None:
            self._calls.close()
        self._dash = self._recv = self._ctrl = None
        self._calls = None
        self._connected = False
        self._moving = False
        self._watchdog.disarmed()

    # ---- reading the controller ------------------------------------------------------------
    def _read(self) -> ControllerState:
        """Runs on the worker: every value the driver watches, in one pass."""
        r, c = self._recv, self._ctrl
        st = ControllerState(
            receive_connected=bool(r.isConnected()),
            control_connected=bool(c.isConnected()) if c is not None else False,
            timestamp=float(r.getTimestamp()),
            q=_vec(r.getActualQ(), 6, "getActualQ"),
            qd=_vec(r.getActualQd(), 6, "getActualQd"),
            tcp_force=_vec(r.getActualTCPForce(), 6, "getActualTCPForce"),
            safety_mode=int(r.getSafetyMode()),
            robot_mode=int(r.getRobotMode()),
            protective_stop=bool(r.isProtectiveStopped()),
            emergency_stop=bool(r.isEmergencyStopped()),
            runtime_state=int(r.getRuntimeState()),
        )
        self._watchdog.seen(st.program_running)
        return st

    def _state(self) -> ControllerState:
        self._require_connected()
        st = self._call(self._read, what="reading the controller state")
        if not st.receive_connected:
            self._close_quietly()
            raise RobotDisconnected(f"UR5e at {self.host}: the RTDE connection closed: check the network cable "
                                    f"and the controller, then connect again")
        return st

    def _require_connected(self) -> None:
        if not self._connected or self._recv is None:
            raise RobotDisconnected(f"UR5e at {self.host}: not connected" + (f" ({self._message})" if self._message else ""))

    def status(self) -> RobotStatus:
        if not self._connected:
            return RobotStatus(False, RobotMode.DISCONNECTED, message=self._message)
        try:
            st = self._state()
        except RobotDisconnected as e:
            return RobotStatus(False, RobotMode.DISCONNECTED, message=str(e))
        latched_ps = isinstance(self._latched, ProtectiveStop)
        if st.emergency_stop or st.safety_mode in EMERGENCY_STOP_MODES:
            return RobotStatus(True, RobotMode.EMERGENCY_STOP, emergency_stop=True,
                               message="emergency stop engaged: release it, power on and release the brakes")
        if st.protective_stop or latched_ps:
            msg = str(self._latched) if self._latched else "protective stop: look at the cell, then unlock it"
            return RobotStatus(True, RobotMode.PROTECTIVE_STOP, protective_stop=True, message=msg)
        if self._watchdog_stopped(st):
            return RobotStatus(True, RobotMode.IDLE, message=f"{self._watchdog_stop_line()}: the next motion restarts it")
        problem = self._not_ready(st)
        if problem:
            return RobotStatus(True, RobotMode.FAULT, message=problem)
        return RobotStatus(True, RobotMode.RUNNING if self._moving else RobotMode.IDLE, message=self._message)

    def _watchdog_stopped(self, st: ControllerState) -> bool:
        """The control script is not running, the arm is otherwise ready, and this driver's
        feeding of the RTDE watchdog lapsed since it was armed: the watchdog stopped it."""
        return (not st.program_running and self._ctrl is not None and self._latched is None
                and not self._tool_problem and st.safety_mode == SafetyMode.NORMAL and not st.protective_stop
                and not st.emergency_stop and st.robot_mode == ControllerRobotMode.RUNNING and self._watchdog.fired)

    def _watchdog_stop_line(self) -> str:
        return (f"the RTDE watchdog stopped the control script (this process sent the controller nothing for "
                f"{self._watchdog.fired_gap_s or 0.0:.2f} s; the watchdog allows {self._watchdog.period_s:.2f} s)")

    def _restart_after_watchdog(self, st: ControllerState) -> ControllerState:
        """Before a motion: a script the watchdog stopped is uploaded again (and the watchdog
        re-armed); ``last_watchdog_stop`` records it."""
        self.last_watchdog_stop = None
        if not self._watchdog_stopped(st):
            return st
        stop = WatchdogStop(self._watchdog.fired_gap_s or 0.0, self._watchdog.period_s,
                            f"{self._watchdog_stop_line()}; restarted it before this motion")
        self._restart_program()
        self.last_watchdog_stop = stop
        self._message = stop.message
        return self._state()

    def _not_ready(self, st: ControllerState) -> str:
        """Why the arm may not start a motion now ("" if it may)."""
        if st.safety_mode != SafetyMode.NORMAL:
            return (f"the safety mode is {safety_mode_name(st.safety_mode)}, not normal: nothing moves until the "
                    f"teach pendant shows normal mode")
        if st.robot_mode != ControllerRobotMode.RUNNING:
            return (f"the arm is {robot_mode_name(st.robot_mode)}: power it on and release the brakes on the teach "
                    f"pendant")
        if self._tool_problem:
            return self._tool_problem
        if self._ctrl is None or not st.program_running or not st.control_connected:
            return ("ur-rtde's control script is not running on the controller (stopped from the pendant, or after a "
                    "stop): unlock_protective_stop or connect again to start it")
        return ""

    def joint_positions(self) -> np.ndarray:
        return self._state().q.copy()

    def flange_pose(self) -> np.ndarray:
        """T_base_flange: the nominal DH forward kinematics (``hardware.ur5e.dh.fk_dh``) of the
        measured joints, the same model the twin and the planner use. Not the controller's TCP
        pose: that depends on its TCP setting and its factory calibration."""
        return fk_dh(self.joint_positions())

    def check_report(self) -> CheckReport:
        """The controller as a person checks it before a run (reads only; moves nothing)."""
        st = self._state()
        s = self.settings
        lines = [f"controller:      {self.host}, PolyScope {self.polyscope_version}"]
        try:
            lines[0] += f", serial {self._call(self._dash.getSerialNumber, what='getSerialNumber')}"
        except RobotDisconnected:
            pass
        lines.append(f"modes:           robot {robot_mode_name(st.robot_mode)}, safety {safety_mode_name(st.safety_mode)}, "
                     f"control script {'running' if st.program_running else 'not running'}")
        if self._ctrl is not None:
            tcp = _vec(self._call(self._ctrl.getTCPOffset, timeout=COMMAND_TIMEOUT_S, what="getTCPOffset"), 6,
                       "getTCPOffset")
            lines.append(f"TCP offset:      {_fmt(tcp)} (push rod {_fmt(s.tcp_offset)})")
        payload = float(self._call(self._recv.getPayload, what="getPayload"))
        lines.append(f"payload:         {payload:.3f} kg (push rod and camera {s.payload_mass:.3f} kg)")
        pose = _vec(self._call(self._recv.getActualTCPPose, what="getActualTCPPose"), 6, "getActualTCPPose")
        lines.append(f"TCP pose:        {_fmt(pose)} (the controller's, with its TCP setting)")
        lines.append(f"TCP force:       {_fmt(st.tcp_force)} ({st.force:.1f} N)")
        stopped = self._watchdog_stopped(st)
        lines.append(f"RTDE watchdog:   {s.watchdog_hz:g} Hz, armed when the control script starts" +
                     (f"; {self._watchdog_stop_line()}: the next motion restarts it" if stopped else ""))
        problem = ("" if stopped else self._not_ready(st)) or ("protective stop" if st.protective_stop else "") or \
            ("emergency stop" if st.emergency_stop else "")
        if problem:
            lines.append(f"problem:         {problem}")
        return CheckReport(lines, not problem)

    # ---- motion --------------------------------------------------------------------------------
    def execute(self, trajectory: JointTrajectory) -> np.ndarray:
        """Stream the trajectory with servoJ and return the measured final joints.

        Refuses before moving (MotionRefused; ProtectiveStop / EmergencyStop while one is
        active) anything the preconditions or the controller's state forbid. Stops the arm and
        raises ProtectiveStop / EmergencyStop / RobotDisconnected on any fault during it."""
        # The main loop is here, and the watchdog is fed now, not at the kicker's next turn:
        # the checks below and the first commands go out well within one watchdog period.
        liveness.check_in()
        if self._ctrl is not None and self._calls is not None and self._kick_watchdog() is True:
            self._watchdog.fed()
        st = self._restart_after_watchdog(self._state())
        self._refuse_unless_ready(st)
        problems = trajectory_problems(trajectory, self.settings.limits, st.q, self.settings.start_tolerance)
        if problems:
            raise MotionRefused(f"UR5e: refused the trajectory before moving: {'; '.join(problems)}")
        self.last_guard_stop = None
        stream = servo_stream(trajectory, self.settings.period_s)
        if not len(stream.times):
            return st.q.copy()
        self._stop_requested.clear()
        if self._call(self._ctrl.zeroFtSensor, timeout=COMMAND_TIMEOUT_S, what="zeroFtSensor") is not True:
            raise MotionRefused(f"UR5e: zeroFtSensor was refused before moving ({self._why_refused()}); nothing moved")
        self._moving = True
        try:
            return self._stream(stream, trajectory.positions[-1])
        except RobotDisconnected as lost:
            # The link is gone: stop commands would only wait on stale state. The controller
            # holds the arm at the last servo target (ur-rtde's script keeps servoing it) until
            # nothing has come from here for a watchdog period: then its RTDE watchdog stops it.
            gap = self._watchdog.gap_s()
            self._close_quietly()
            if gap > self._watchdog.period_s:
                lost = RobotDisconnected(f"{lost} (nothing went to the controller for {gap:.2f} s, longer than the RTDE "
                                         f"watchdog's {self._watchdog.period_s:.2f} s: the watchdog stopped the control "
                                         f"script)")
            self._message = str(lost)
            raise lost from None
        except HardwareFault as fault:
            self._safe_stop()
            if isinstance(fault, ProtectiveStop):
                self._latched = fault
            raise
        except BaseException:
            self._safe_stop()
            raise
        finally:
            self._moving = False

    def _refuse_unless_ready(self, st: ControllerState) -> None:
        if st.emergency_stop or st.safety_mode in EMERGENCY_STOP_MODES:
            raise EmergencyStop("UR5e: refused to move: the emergency stop is engaged: release it, power on and "
                                "release the brakes on the teach pendant, then connect again")
        if st.protective_stop or st.safety_mode == SafetyMode.PROTECTIVE_STOP or self._latched is not None:
            why = f" ({self._latched})" if self._latched is not None else ""
            raise ProtectiveStop(f"UR5e: refused to move: in a protective stop{why}; look at the cell, remove the "
                                 f"cause, then unlock_protective_stop(confirm=True)")
        problem = self._not_ready(st)
        if problem:
            raise MotionRefused(f"UR5e: refused to move: {problem}")

    def _cycle(self, q: list[float], t_prev):
        """Runs on the worker: wait out the last period, send one servo point, read the state."""
        c = self._ctrl
        if t_prev is not None:
            c.waitPeriod(t_prev)
        t0 = c.initPeriod()
        # Never send on a link that is down: ur-rtde then reconnects inside servoJ while its
        # receive thread is tearing the old connection down, a race that crashed the process
        # now and then in the dropped-connection test (a segfault: no safe stop, no record).
        # The reading below shows the lost link, and the cycle check raises for it.
        if not (c.isConnected() and self._recv.isConnected()):
            return t0, False, self._read()
        ok = c.servoJ(q, 0.0, 0.0, self.settings.period_s, SERVO_LOOKAHEAD_S, SERVO_GAIN)
        return t0, ok, self._read()

    def _stream(self, stream: ServoStream, q_final: np.ndarray) -> np.ndarray:
        s = self.settings
        period = s.period_s
        lag = max(int(round(SERVO_LOOKAHEAD_S / period)), 1)  # the arm trails the stream by ~lookahead
        t_prev = None
        last_stamp, last_change = None, time.monotonic()
        n = len(stream.times)
        k = 0
        late = 0
        max_cycle = max_follow = max_track = max_force = max_contact = 0.0
        settle_start = None
        t_start = time.monotonic()
        t_cycle = t_start
        st = None
        forces: collections.deque = collections.deque(maxlen=max(1, round(FORCE_WINDOW_S / period)))
        while True:
            streaming = k < n
            q_cmd = stream.q[k] if streaming else q_final
            segment = stream.segments[min(k, n - 1)]
            t_prev, ok, st = self._call(self._cycle, [float(x) for x in q_cmd], t_prev, timeout=CYCLE_TIMEOUT_S,
                                        what="servoJ cycle")
            liveness.check_in()
            if ok is True:
                self._watchdog.fed()
            now = time.monotonic()
            dt = now - t_cycle
            t_cycle = now
            if k > 0:
                max_cycle = max(max_cycle, dt)
                late += dt > 1.5 * period
            if st.timestamp != last_stamp:
                last_stamp, last_change = st.timestamp, now
            where = f"t = {min(k, n - 1) * period + period:.2f} s" + (f" ({segment})" if segment else "")
            self._check_cycle(st, ok, now - last_change, where)
            forces.append(st.force)
            force = sum(forces) / len(forces)
            pushing = stream.in_contact(min(k, n - 1))
            max_force = max(max_force, force)
            if pushing:
                max_contact = max(max_contact, force)
            limit = s.push_force_limit if pushing else s.contact_force_limit
            if force > limit:
                kind = "while pushing" if pushing else "outside the contact segments (a collision)"
                self._force_stop(f"{force:.1f} N at the TCP ({FORCE_WINDOW_S * 1000:.0f} ms mean) {kind} at {where} "
                                 f"(limit {limit:.0f} N)")
            if s.push_guard_force is not None and self.last_guard_stop is None and k < n and stream.in_push(k) \
                    and force > s.push_guard_force:
                # A jammed push: the stream ends here, no fault. The arm trails the points sent by
                # the servo's lookahead, and a stiff jam turns any further travel into force, so
                # the stream first goes back the way it came, point by point, as far as the arm
                # trails plus one force window (a path it has just travelled), and holds there,
                # checked as every cycle until it is still; the caller lifts it off.
                self.last_guard_stop = GuardStop(k * period + period, force, s.push_guard_force)
                back = stream.q[max(k - lag - len(forces), 0):k][::-1]
                t_back = stream.times[k] + period * np.arange(1, len(back) + 1)
                stream = ServoStream(np.concatenate([stream.times[:k + 1], t_back]), np.concatenate([stream.q[:k + 1], back]),
                                     stream.segments[:k + 1] + [stream.segments[k]] * len(back))
                n = len(stream.times)
                q_final = stream.q[-1]
            if k > 0:
                max_track = max(max_track, float(np.max(np.abs(st.q - stream.q[min(k - 1, n - 1)]))))
            ref = stream.q[max(min(k, n) - lag, 0)] if k < n + lag else q_final
            follow = float(np.max(np.abs(st.q - ref)))
            max_follow = max(max_follow, follow)
            if follow > FOLLOWING_ERROR_LIMIT:
                j = int(np.argmax(np.abs(st.q - ref)))
                raise ProtectiveStop(
                    f"UR5e: the arm trails the servo stream by {math.degrees(follow):.1f} deg on {JOINT_NAMES[j]} at "
                    f"{where}: it is blocked, or the speed slider on the teach pendant is below 100 %; stopped")
            if self._stop_requested.is_set():
                raise HardwareFault(f"UR5e: the motion was stopped on request (stop()) at {where}")
            k += 1
            if k <= n:
                continue
            settle_start = settle_start or now
            err = float(np.max(np.abs(st.q - q_final)))
            if (err < SETTLE_TOLERANCE and float(np.max(np.abs(st.qd))) < SETTLE_SPEED) or \
                    now - settle_start > SETTLE_TIMEOUT_S:
                break
        if self._call(self._ctrl.servoStop, STOP_DECELERATION, timeout=COMMAND_TIMEOUT_S, what="servoStop") is not True:
            self._raise_for_state(self._state(), f"servoStop at the end of the motion was refused ({self._why_refused()})")
        final = self._state()
        self.last_execution = ExecutionReport(
            cycles=k, duration_s=time.monotonic() - t_start, late_cycles=int(late), max_cycle_s=max_cycle,
            max_following_error=max_follow, max_tracking_error=max_track, max_force=max_force, max_contact_force=max_contact,
            settle_s=time.monotonic() - (settle_start or time.monotonic()),
            final_error=float(np.max(np.abs(final.q - q_final))),
        )
        return final.q.copy()

    def _check_cycle(self, st: ControllerState, servo_ok: Any, stale_s: float, where: str) -> None:
        """Raise for anything that must stop the motion in this cycle's reading."""
        if not st.receive_connected or not st.control_connected:
            raise RobotDisconnected(f"UR5e at {self.host}: lost the connection to the controller at {where}: check the "
                                    f"network cable and the controller, then connect again")
        if stale_s > STALE_DATA_S:
            raise RobotDisconnected(f"UR5e at {self.host}: the controller stopped sending data ({stale_s * 1000:.0f} ms "
                                    f"without a new state) at {where}: check the network and the controller, then "
                                    f"connect again")
        self._raise_for_state(st, f"at {where}")
        if servo_ok is not True:
            # The controller refuses servoJ the moment it stops itself, a cycle or more (on a
            # busy host) before its data shows why: read again for a moment, so a protective
            # stop is reported as one. The controller has already stopped the arm.
            deadline = time.monotonic() + REFUSAL_EXPLAIN_S
            while True:
                self._raise_for_state(self._state(), f"at {where}")
                if time.monotonic() > deadline:
                    break
                time.sleep(0.01)
            raise RobotDisconnected(f"UR5e at {self.host}: servoJ was refused at {where} ({self._why_refused()}); "
                                    f"connect again")

    def _raise_for_state(self, st: ControllerState, where: str) -> None:
        if st.emergency_stop or st.safety_mode in EMERGENCY_STOP_MODES:
            raise EmergencyStop(f"UR5e: emergency stop {where}: release the button, power on and release the brakes "
                                f"on the teach pendant, then connect again")
        if st.protective_stop or st.safety_mode == SafetyMode.PROTECTIVE_STOP:
            raise ProtectiveStop(f"UR5e: the controller raised a protective stop {where}: look at the cell, remove the "
                                 f"cause, then unlock_protective_stop(confirm=True)")
        if st.safety_mode != SafetyMode.NORMAL:
            raise ProtectiveStop(f"UR5e: the safety system left normal mode ({safety_mode_name(st.safety_mode)}) "
                                 f"{where}; stopped: see the teach pendant")
        if st.robot_mode != ControllerRobotMode.RUNNING:
            raise ProtectiveStop(f"UR5e: the arm went to {robot_mode_name(st.robot_mode)} {where}; stopped: power on "
                                 f"and release the brakes on the teach pendant")
        if not st.program_running and self._watchdog.fired:
            raise HardwareFault(f"UR5e at {self.host}: {self._watchdog_stop_line()} {where}; the controller stopped the "
                                f"arm: this process was frozen or stalled; look at the cell, then run again")
        if not st.program_running:
            raise RobotDisconnected(f"UR5e at {self.host}: ur-rtde's control script stopped on the controller {where} "
                                    f"(Stop pressed on the pendant, or another program started); connect again")

    def _why_refused(self) -> str:
        try:
            st = self._call(self._read, what="reading the controller state")
        except HardwareFault as e:
            return str(e)
        return (f"safety mode {safety_mode_name(st.safety_mode)}, arm {robot_mode_name(st.robot_mode)}, "
                f"script {'running' if st.program_running else 'not running'}")

    def _force_stop(self, what: str) -> None:
        """Too much force at the TCP: a protective stop on the controller, as a collision."""
        triggered = False
        try:
            # ur-rtde returns False here even when it worked (the stop ends its script), so
            # the controller's safety state says whether it did.
            self._call(self._ctrl.triggerProtectiveStop, timeout=COMMAND_TIMEOUT_S, what="triggerProtectiveStop")
            deadline = time.monotonic() + CALL_TIMEOUT_S
            while time.monotonic() < deadline and not triggered:
                triggered = self._call(self._read, what="reading the controller state").protective_stop
                time.sleep(0.01)
        except HardwareFault:
            pass
        raise ProtectiveStop(f"UR5e: {what}: " + ("protective stop raised on the controller" if triggered else
                                                 "stopped (the controller did not confirm a protective stop)") +
                             "; look at the cell, then unlock_protective_stop(confirm=True)")

    def stop(self) -> None:
        """Stop motion now (servoStop, then stopJ, each bounded). Safe in any state: does
        nothing when not connected, and never raises. Called from another thread while
        execute() streams, it makes execute() stop the arm and raise HardwareFault."""
        if self._moving:
            self._stop_requested.set()
            return
        self._safe_stop()

    def _safe_stop(self) -> None:
        if self._ctrl is None or self._calls is None or self._calls.wedged is not None:
            return
        for fn, what in ((self._ctrl.servoStop, "servoStop"), (self._ctrl.stopJ, "stopJ")):
            try:
                self._call(fn, STOP_DECELERATION, timeout=COMMAND_TIMEOUT_S, what=what)
            except HardwareFault:
                return
        self._moving = False

    # ---- after a protective stop -----------------------------------------------------------------
    def unlock_protective_stop(self, confirm: bool) -> None:
        """Release a protective stop and make the driver usable again. Only with
        ``confirm=True``: a person has looked at the cell and removed the cause. Retries while
        the controller refuses (it does for 5 s after the stop), then restarts ur-rtde's
        control script. Raises MotionRefused without confirm, EmergencyStop during an e-stop,
        ProtectiveStop if the controller keeps refusing."""
        if confirm is not True:
            raise MotionRefused("UR5e: unlock_protective_stop needs confirm=True from a person who has looked at the "
                                "cell and removed the cause of the stop")
        st = self._state()
        if st.emergency_stop or st.safety_mode in EMERGENCY_STOP_MODES:
            raise EmergencyStop("UR5e: cannot unlock during an emergency stop: release the button, power on and "
                                "release the brakes on the teach pendant first")
        if st.protective_stop or st.safety_mode == SafetyMode.PROTECTIVE_STOP:
            deadline = time.monotonic() + UNLOCK_RETRY_S
            while True:
                try:
                    self._call(self._dash.unlockProtectiveStop, timeout=COMMAND_TIMEOUT_S, what="unlockProtectiveStop",
                               raw=True)
                    break
                except HardwareFault:
                    raise
                except Exception as e:  # noqa: BLE001 - ur-rtde throws unless the reply is the expected one
                    if time.monotonic() > deadline:
                        raise ProtectiveStop(f"UR5e: the controller refused to unlock the protective stop ({e}): see "
                                             f"the teach pendant") from None
                    time.sleep(UNLOCK_POLL_S)
            self._call(self._dash.closeSafetyPopup, what="closeSafetyPopup")
            deadline = time.monotonic() + COMMAND_TIMEOUT_S
            while self._state().safety_mode != SafetyMode.NORMAL:
                if time.monotonic() > deadline:
                    raise ProtectiveStop("UR5e: the protective stop was unlocked but the safety mode did not return "
                                         "to normal: see the teach pendant")
                time.sleep(0.02)
        self._latched = None
        self._restart_program()

    def _restart_program(self) -> None:
        """ur-rtde's control script ends with a protective stop: upload it again (or build a
        new control interface if that does not bring it back)."""
        if self._ctrl is not None and self._call(self._ctrl.isProgramRunning, what="isProgramRunning") is True:
            return
        if self._ctrl is not None:
            if self._call(self._ctrl.reuploadScript, timeout=COMMAND_TIMEOUT_S, what="reuploadScript") is True:
                deadline = time.monotonic() + PROGRAM_START_TIMEOUT_S
                while time.monotonic() < deadline:
                    if self._call(self._ctrl.isProgramRunning, what="isProgramRunning") is True:
                        self._arm_watchdog()
                        self._check_tool()
                        return
                    time.sleep(0.02)
            ctrl, self._ctrl = self._ctrl, None
            try:
                self._call(ctrl.disconnect, timeout=DISCONNECT_TIMEOUT_S, what="RTDEControlInterface.disconnect")
            except HardwareFault:
                pass
        self._open_control(time.monotonic() + PROGRAM_START_TIMEOUT_S)
