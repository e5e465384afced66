"""UR5eRobot: the real UR5e behind ``hardware.interfaces.Robot``, over ur-rtde 1.6.5.

Three ur-rtde objects: ``DashboardClient`` (remote-control check, unlock), ``RTDEReceiveInterface``
(joints, force, modes; read every servo cycle) and ``RTDEControlInterface`` (uploads ur-rtde's
control script and streams servoJ). Safety contract:

- ``connect`` never blocks past ``connect_timeout_s``: the controller is probed with plain
  sockets first (``probe``), because ur-rtde's constructors block forever on a host that
  accepts and never answers. A controller in Local Control is refused, and so is any arm
  but a UR5e with PolyScope 5 (``getRobotModel`` "UR5", ``polyscopeVersion`` 5.x):
  RobotDisconnected naming the model, the version and the address. ``identity`` then says
  which arm it is (model, serial number, PolyScope version).
- At connect the controller's TCP offset and payload (mass and centre of gravity) are compared
  with the push rod's; on a mismatch ``execute`` refuses (MotionRefused) and ``status``
  reports a fault.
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
- Every ur-rtde object lives in a process of its own (``link``: ur-rtde crashed this one in its
  reconnect). Every call has a deadline; one that overruns, a child that dies and an exception
  from the library are RobotDisconnected, and a lost link kills the child. Every return value
  is checked: the library prints its errors and returns False or stale values.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from typing import Any, NamedTuple

import numpy as np

from hardware import liveness
from hardware.errors import (
    EmergencyStop,
    HardwareFault,
    MotionRefused,
    OutsideSafetyLimits,
    ProtectiveStop,
    RobotDisconnected,
)
from hardware.preconditions import trajectory_problems
from hardware.types import FORCE_WINDOW_S, DeviceIdentity, GuardStop, JointTrajectory, RobotMode, RobotStatus
from hardware.ur5e.codes import (
    EMERGENCY_STOP_MODES,
    POLYSCOPE_MAJOR,
    ROBOT_MODEL,
    ControllerRobotMode,
    RuntimeState,
    SafetyMode,
    describe_safety_status,
    robot_mode_name,
    safety_mode_name,
    safety_status_from_dashboard,
)
from hardware.ur5e.calls import ControllerState, vec as _vec
from hardware.ur5e.dh import JOINT_NAMES, UR5E_DH, DHLink, fk_dh
from hardware.ur5e import kinematics as kin
from hardware.ur5e.link import CallTimedOut, Link, LinkLost, start_link
from hardware.ur5e.pose import matrix_to_pose, pose_to_matrix, rotation_angle_between
from hardware.ur5e.probe import ProbeFailed, probe_dashboard, probe_rtde
from hardware.ur5e.servo import ServoStream, servo_stream
from hardware.ur5e.settings import UR5eSettings
from hardware.ur5e.watchdog import STALE_READING_S, WatchdogFeeder, WatchdogStop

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
DISCONNECT_TIMEOUT_S = 3.0  # all three disconnects, one after the other; each sleeps 0.5 s; then the child exits
# The controller's timestamp not advancing this long means the data stream stopped. Not
# shorter: a busy host PC (or this test machine) can stall a process for ~0.1 s.
STALE_DATA_S = 0.25
REFUSAL_EXPLAIN_S = 0.25  # s: how long a refused servoJ waits for the controller data to say why
# After the last point: keep streaming it until the arm is there (within SETTLE_TOLERANCE) and
# still. Not there by the servo's lookahead plus this margin after the last point, in the
# controller's time, is a fault (held back: blocked, or slowed by the speed slider), never a
# success. The twin's arm settles within ~0.1 s of the lookahead.
ARRIVAL_MARGIN_S = 0.5
SETTLE_TOLERANCE = math.radians(0.05)
SETTLE_SPEED = math.radians(0.5)  # rad/s
# The arm trailing its servo target by more than this is blocked or slowed (speed slider).
FOLLOWING_ERROR_LIMIT = math.radians(15.0)
# ur-rtde's getSpeedScalingCombined (the pendant's speed slider times the controller's own
# slowing) below this is a slider below 100 % (the pendant moves it in 1 % steps): no motion
# starts, and a motion stops as a fault the cycle it drops.
FULL_SPEED_SCALING = 0.999
# The controller refuses an unlock for 5 s after a protective stop; keep asking this long.
UNLOCK_RETRY_S = 7.0
UNLOCK_POLL_S = 0.25
# The controller's safety limits are asked of the trajectory's waypoints before it moves, one
# control-script round trip per question (16-24 ms each on the loaded test host against the
# emulator): not every waypoint (the planner's are 20 ms apart), but one every this many
# seconds, every segment's end, each joint's extremes (so the joint limits are judged exactly)
# and the lowest TCP point (so a horizontal plane under the table is).
SAFETY_CHECK_SPACING_S = 0.5
# m/s: the fastest a touch() may bring the tool onto a surface (the table touch-off)
TOUCH_MAX_SPEED = 0.010
# A touch's guarded part waits for the arm: a point more than TOUCH_MAX_LEAD (the tool point)
# ahead of the arm's last measured position is sent again instead of the next one, for up to
# TOUCH_WAIT_S of controller time per point. The twin's table is stiff (about 0.5 N per um the
# target goes past the surface), so each cycle the host reads the force late (a busy host, its
# receive thread starved) used to be another 2 N at 1.5 mm/s: up to 12 N at the guard's
# reading, a protective stop. Waiting lets a late reading catch up before the target moves
# on; the wait is bounded, so a steady tracking offset only slows the descent, never stops it.
TOUCH_MAX_LEAD = 8e-6  # m
TOUCH_WAIT_S = 0.02
# What the receive interface subscribes to (all the driver reads, nothing more).
RECEIVE_VARIABLES = (
    "timestamp", "actual_q", "actual_qd", "actual_TCP_pose", "actual_TCP_force", "robot_mode", "safety_mode",
    "safety_status_bits", "robot_status_bits", "runtime_state", "payload",
    "payload_cog", "speed_scaling", "target_speed_fraction",
)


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


class SafetyCheck(NamedTuple):
    """What execute() asked the controller's safety limits before the motion (both checks
    at each waypoint asked)."""

    waypoints: int  # asked
    of: int  # the trajectory's waypoints
    seconds: float  # wall time of all the round trips


def safety_check_indices(trajectory: JointTrajectory, spacing_s: float, T_flange_tcp: np.ndarray,
                         table: tuple[DHLink, ...] = UR5E_DH) -> list[int]:
    """The waypoints whose safety limits the controller is asked, in order: one every
    ``spacing_s`` from the first, the last of every segment (and of the trajectory), the
    lowest and highest position of each joint, and the waypoint whose TCP is lowest in the
    base frame."""
    n = len(trajectory.times)
    if not n:
        return []
    P, t = trajectory.positions, trajectory.times
    chosen = {n - 1}
    chosen.update(int(i) for i in np.searchsorted(t, np.arange(t[0], t[-1], spacing_s)))
    seg = trajectory.segments
    chosen.update(i for i in range(n - 1) if seg and seg[i] != seg[i + 1])
    chosen.update(int(i) for i in np.argmin(P, axis=0))
    chosen.update(int(i) for i in np.argmax(P, axis=0))
    chosen.add(int(np.argmin([(fk_dh(q, table) @ T_flange_tcp)[2, 3] for q in P])))
    return sorted(i for i in chosen if i < n)


class CheckReport(NamedTuple):
    """What ``check_report`` found: lines for a person, and whether execute() would start."""

    lines: list[str]
    ready: bool


def _fmt(v) -> str:
    return "[" + ", ".join(f"{x:.4f}" for x in v) + "]"


class UR5eRobot:
    def __init__(self, settings: UR5eSettings):
        if not isinstance(settings, UR5eSettings):
            raise TypeError(f"UR5eRobot takes UR5eSettings, got {type(settings).__name__}")
        self.settings = settings
        self._link: Link | None = None
        self._fn = self._dash = self._recv = self._ctrl = None  # proxies of the child's objects
        self._connected = False
        self._moving = False
        self._tool_problem: str | None = None
        self._kinematics: kin.KinematicsFit | None = None  # fitted at connect (``_check_kinematics``)
        self._kinematics_problem: str | None = None
        self.kinematics_report: dict | None = None  # what the last connect found of the arm's kinematics
        self._latched: HardwareFault | None = None  # a stop the driver raised, until unlocked
        self._stop_requested = threading.Event()  # stop() from another thread during execute()
        self._guard_force: float | None = None  # touch(): this motion's guard instead of push_guard_force
        self._touch_tip: np.ndarray | None = None  # touch(): the tool point whose lead is bounded
        self._message = ""
        self.polyscope_version = ""
        self.serial_number = ""
        self.robot_model = ""
        self.connect_checks = ""  # what the last connect checked, one line (``_connect_checks``)
        self.last_execution: ExecutionReport | None = None
        self.last_guard_stop: GuardStop | None = None  # how the last execute() ended a push early
        self.last_safety_check: SafetyCheck | None = None  # what the last execute() asked the controller
        # the RTDE watchdog had stopped the control script before the last execute(), which restarted it
        self.last_watchdog_stop: WatchdogStop | None = None
        self._watchdog = WatchdogFeeder(settings.watchdog_hz, self._kick_watchdog, self._program_running,
                                        lambda: not self._moving and self._ctrl is not None, f"ur5e-{settings.host}")

    @property
    def host(self) -> str:
        return self.settings.host

    # ---- library calls -------------------------------------------------------------------
    def _call(self, fn, *args, timeout: float = CALL_TIMEOUT_S, what: str = "", raw: bool = False) -> Any:
        """A ur-rtde call in the child with its deadline. An overrun is a lost link
        (RobotDisconnected), and so is a child that died; so is a library error, unless ``raw``
        (then the library's exception comes through)."""
        what = what or getattr(fn, "__name__", "ur-rtde call")
        if self._link is None:
            raise RobotDisconnected(f"UR5e at {self.host}: not connected (call connect first)")
        try:
            return self._link.call(fn, *args, timeout=timeout, what=what)
        except CallTimedOut as e:
            self._lose_link(f"ur-rtde {e}")
            raise RobotDisconnected(f"UR5e at {self.host}: ur-rtde {e}: the controller stopped answering; "
                                    f"check the network cable and the controller, then connect again") from None
        except LinkLost as e:
            self._lose_link(str(e))
            raise RobotDisconnected(f"UR5e at {self.host}: {e}: the link to the controller is lost; check the "
                                    f"network cable and the controller, then connect again") from None
        except HardwareFault:
            raise
        except Exception as e:  # noqa: BLE001 - ur-rtde raises RuntimeError and friends for everything
            if raw:
                raise
            raise RobotDisconnected(f"UR5e at {self.host}: {what} failed ({type(e).__name__}: {e}): check the "
                                    f"controller and the network, then connect again") from None

    def _lose_link(self, why: str) -> None:
        """The link is lost: kill the ur-rtde process (SIGKILL) and reap it, so none of its
        objects reconnects later (one would send stopScript to the next session's script)."""
        self._watchdog.stop(wait_s=0.0)  # a kick waiting for the link ends with it
        if self._link is not None:
            self._link.kill(why)
        self._forget()
        self._message = why

    def _forget(self) -> None:
        self._link = None
        self._fn = self._dash = self._recv = self._ctrl = None
        self._connected = False
        self._moving = False
        self._kinematics = None
        self._kinematics_problem = None
        self._watchdog.disarmed()

    # ---- connect / disconnect --------------------------------------------------------------
    def connect(self) -> None:
        """Connect to the controller within ``connect_timeout_s``; RobotDisconnected (one line
        naming the address and what to check) if it cannot be reached or is in Local Control.
        Connecting while a protective stop is active succeeds; execute() then refuses until
        ``unlock_protective_stop``."""
        if self._connected:
            return
        s = self.settings
        deadline = time.monotonic() + s.connect_timeout_s
        self._probe(deadline, "dashboard")
        started = time.monotonic()
        try:
            self._link = start_link(f"ur5e-{self.host}")
        except LinkLost as e:
            raise RobotDisconnected(f"UR5e at {self.host}: {e}") from None
        deadline += time.monotonic() - started  # the child's start is this computer's time, not the controller's
        self._fn = self._link.remote("calls")
        try:
            self._call(self._fn.open_dashboard, self.host, max(int(self._left(deadline) * 1000), 1),
                       timeout=self._left(deadline) + CALL_TIMEOUT_S, what="DashboardClient.connect")
            self._dash = self._link.remote("dash")
            # Which arm first: ur-rtde answers isInRemoteControl False on PolyScope before 5.6.
            self._check_identity()
            remote = self._call(self._dash.isInRemoteControl, what="DashboardClient.isInRemoteControl")
            if remote is not True:
                raise RobotDisconnected(
                    f"UR5e at {self.host} is in Local Control: switch the teach pendant to Remote Control "
                    f"(top right of the screen), then connect again")
            self._probe(deadline, "rtde")
            self._call(self._fn.open_receive, self.host, s.rtde_frequency_hz, list(RECEIVE_VARIABLES),
                       timeout=self._left(deadline) + CALL_TIMEOUT_S, what="RTDEReceiveInterface")
            self._recv = self._link.remote("recv")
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
                st = self._state()
            self.connect_checks = self._connect_checks(st)
        except BaseException:
            self._close_quietly()
            raise

    def _connect_checks(self, st: ControllerState) -> str:
        """What connect checked, in one line for the person (the app prints it)."""
        if self._ctrl is None:
            return f"checked at connect: Remote Control; the control script is not started ({self._message})"
        tool = "as the push rod's" if self._tool_problem is None else "NOT the push rod's: it will not move"
        slider = f"{st.speed_scaling * 100:.0f} %" + ("" if st.speed_scaling >= FULL_SPEED_SCALING else
                                                     ": it will not move below 100 %")
        return (f"checked at connect: Remote Control; TCP, payload and its centre of gravity {tool}; speed slider "
                f"{slider}; RTDE watchdog {self.settings.watchdog_hz:g} Hz armed; {self._kinematics_line()}")

    def _check_identity(self) -> None:
        """Read which arm this is (model, serial number, PolyScope version); refuse anything
        but a UR5e with PolyScope 5 (RobotDisconnected: the run ends as a hardware fault,
        before anything moved)."""
        self.robot_model = self.serial_number = ""
        self.polyscope_version = str(self._call(self._dash.polyscopeVersion, what="DashboardClient.polyscopeVersion"))
        model, serial = self._asked(self._dash.getRobotModel), self._asked(self._dash.getSerialNumber)
        major = self.polyscope_version.strip().split(".", 1)[0]
        if model != ROBOT_MODEL or major != str(POLYSCOPE_MAJOR):
            raise RobotDisconnected(
                f"refused the controller at {self.host}: it reports model {model!r} with PolyScope "
                f"{self.polyscope_version or '(none)'}; this app drives a UR5e (model {ROBOT_MODEL!r}) with PolyScope "
                f"{POLYSCOPE_MAJOR}.x only: check the address ([robot] host) and the arm")
        self.robot_model, self.serial_number = model, serial

    def _asked(self, fn) -> str:
        """A dashboard query's answer, or what went wrong (ur-rtde refuses some queries itself
        on PolyScope before 5.6: the refusal then names its reason)."""
        what = f"DashboardClient.{fn.__name__}"
        try:
            return str(self._call(fn, what=what, raw=True)).strip()
        except HardwareFault:
            raise
        except Exception as e:  # noqa: BLE001 - ur-rtde throws RuntimeError for a query it will not send
            return f"unknown ({what} failed: {e})"

    @property
    def identity(self) -> DeviceIdentity | None:
        """Which arm this is, read at connect (None before a connect that passed the check)."""
        if not self.robot_model:
            return None
        return DeviceIdentity("robot", self.robot_model, self.serial_number, f"PolyScope {self.polyscope_version}")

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

    def _open_control(self, deadline: float) -> None:
        """Create the control interface (it uploads and starts ur-rtde's control script), check
        the controller's tool settings against the push rod and (once per connection) the
        app's kinematics against the controller's, then arm the RTDE watchdog."""
        self._probe(time.monotonic() + self.settings.connect_timeout_s, "rtde")
        self._call(self._fn.open_control, self.host, self.settings.rtde_frequency_hz,
                   timeout=self._left(deadline) + CALL_TIMEOUT_S, what="RTDEControlInterface")
        self._ctrl = self._link.remote("ctrl")
        if self._call(self._ctrl.isProgramRunning, what="RTDEControlInterface.isProgramRunning") is not True:
            raise RobotDisconnected(f"UR5e at {self.host}: ur-rtde's control script did not start on the controller: "
                                    f"check Remote Control mode and that no other program is running")
        self._check_tool()
        if self._kinematics is None:
            # Before the watchdog is armed: the fit computes for a while between its questions
            # (longer on a loaded host), and nothing moves during a connect.
            self._check_kinematics()
        self._arm_watchdog()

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
        cog = _vec(self._call(self._recv.getPayloadCog, what="getPayloadCog"), 3, "getPayloadCog")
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
        dcog = float(np.linalg.norm(cog - np.asarray(s.payload_cog)))
        if dcog > s.payload_cog_tolerance:
            problems.append(f"payload centre of gravity is {_fmt(cog)} m, the push rod and camera need "
                            f"{_fmt(s.payload_cog)} m ({dcog * 1000:.1f} mm off; tolerance "
                            f"{s.payload_cog_tolerance * 1000:.1f} mm)")
        self._tool_problem = None
        if problems:
            self._tool_problem = ("the controller's tool settings do not match the push rod: " + "; ".join(problems) +
                                  ": set TCP and payload (mass and centre of gravity) on the teach pendant (Installation > General), "
                                  "then connect again")

    # ---- the arm's own kinematics ------------------------------------------------------------
    @property
    def kinematics(self) -> tuple[DHLink, ...]:
        """The DH table this driver's poses use: the one fitted to this controller's forward
        kinematics at connect (``hardware.ur5e.kinematics``), the nominal one before."""
        return self._kinematics.table if self._kinematics is not None else UR5E_DH

    def _controller_fk(self, q: np.ndarray, tcp: np.ndarray) -> np.ndarray:
        return _vec(self._call(self._ctrl.getForwardKinematics, [float(x) for x in q], [float(x) for x in tcp],
                               timeout=COMMAND_TIMEOUT_S, what="getForwardKinematics"), 6, "getForwardKinematics")

    def _check_kinematics(self) -> None:
        """Fit (or reuse the stored fit of this serial) the arm's kinematics to the
        controller's own forward kinematics, with no motion; the app's model must then agree
        with it within ``kinematics_tolerance`` at every check configuration, or nothing moves.
        Also the error of the nominal and of the fitted model against the controller's TCP pose
        where the arm stands (getActualTCPPose, its TCP setting)."""
        s = self.settings
        tcp = np.asarray(s.tcp_offset, dtype=float)
        serial = self.serial_number if self.serial_number and not self.serial_number.startswith("unknown") else ""
        folder = s.kinematics_dir
        fit, source, saved, backup = None, "", None, None
        stored = kin.load_fit(folder, serial) if folder is not None and serial else None
        if stored is not None and np.allclose(stored.tcp_offset, tcp, atol=1e-9):
            checked = kin.recheck(stored, self._controller_fk, tcp)
            if checked.check_error_mm <= s.kinematics_tolerance * 1000.0:
                fit, source = checked, f"the stored fit of serial {serial} reused"
        if fit is None:
            fit = kin.fit_kinematics(self._controller_fk, serial or "unknown", tcp)
            source = "fitted now"
            if folder is not None and serial and fit.check_error_mm <= s.kinematics_tolerance * 1000.0:
                saved, backup = kin.save_fit(folder, fit)
                source += f", saved to {saved}" + (f" (the previous one kept as {backup.name})" if backup else "")
        self._kinematics = fit
        q = self._state().q
        actual = pose_to_matrix(_vec(self._call(self._recv.getActualTCPPose, what="getActualTCPPose"), 6,
                                     "getActualTCPPose"))
        T_tcp_ctrl = pose_to_matrix(_vec(self._call(self._ctrl.getTCPOffset, timeout=COMMAND_TIMEOUT_S,
                                                    what="getTCPOffset"), 6, "getTCPOffset"))
        before = kin.pose_error(fk_dh(q, UR5E_DH) @ T_tcp_ctrl, actual)
        after = kin.pose_error(fk_dh(q, fit.table) @ T_tcp_ctrl, actual)
        tol_mm = s.kinematics_tolerance * 1000.0
        self._kinematics_problem = None
        if fit.check_error_mm > tol_mm:
            self._kinematics_problem = (
                f"the arm's kinematics model disagrees with the controller's forward kinematics by "
                f"{fit.check_error_mm:.2f} mm at its check configurations (tolerance {tol_mm:.2f} mm, [robot] "
                f"kinematics_tolerance_mm): the fit to this arm's calibration failed; check the controller's "
                f"calibration (Installation > General > Robot calibration), then connect again")
        self.kinematics_report = {
            "source": source, "serial": serial, "tolerance_mm": tol_mm,
            "nominal_at_connect_mm": before[0], "nominal_at_connect_deg": before[1],
            "fitted_at_connect_mm": after[0], "fitted_at_connect_deg": after[1],
            "nominal_check_mm": fit.nominal_error_mm, "fitted_check_mm": fit.check_error_mm,
            "fitted_check_deg": fit.check_error_deg, "check_configurations": kin.CHECK_CONFIGURATIONS,
            "fit_configurations": kin.FIT_CONFIGURATIONS, "deltas": fit.to_dict()["deltas"],
            "saved_to": str(saved) if saved else None, "refused": self._kinematics_problem is not None}

    def _kinematics_line(self) -> str:
        k = self.kinematics_report
        if not k:
            return ""
        verdict = "it will not move" if k["refused"] else f"within {k['tolerance_mm']:.2f} mm"
        return (f"kinematics {k['nominal_at_connect_mm']:.2f} mm / {k['nominal_at_connect_deg']:.3f} deg off the "
                f"controller's TCP pose with the nominal model, {k['fitted_at_connect_mm']:.2f} mm / "
                f"{k['fitted_at_connect_deg']:.3f} deg with the fitted one ({k['fitted_check_mm']:.3f} mm at worst over "
                f"{k['check_configurations']} check configurations, nominal {k['nominal_check_mm']:.2f} mm: {verdict}; "
                f"{k['source']})")

    def disconnect(self) -> None:
        """Stop, end the control script, close every connection. Safe to call twice."""
        if not self._connected and self._link is None:
            return
        self.stop()
        if self._ctrl is not None and self._link is not None and self._link.alive:
            try:
                self._call(self._ctrl.stopScript, timeout=COMMAND_TIMEOUT_S, what="stopScript")
            except HardwareFault:
                pass
        self._close_quietly()
        self._message = ""

    def _close_quietly(self) -> None:
        """End the ur-rtde process: its objects disconnect one after the other and it exits,
        within DISCONNECT_TIMEOUT_S; then it is killed. The kicker ends first (no kick goes out
        beside the disconnects)."""
        self._watchdog.stop(wait_s=COMMAND_TIMEOUT_S)
        if self._link is not None:
            self._link.close(DISCONNECT_TIMEOUT_S)
        self._forget()

    # ---- reading the controller ------------------------------------------------------------
    def _read(self) -> ControllerState:
        """Every value the driver watches, in one pass (``calls.read``, in the ur-rtde process);
        the watchdog's book sees whether the script runs."""
        st = self._call(self._fn.read, what="reading the controller state")
        self._watchdog.seen(st.program_running)
        return st

    def _state(self) -> ControllerState:
        self._require_connected()
        st = self._read()
        if not st.receive_connected:
            self._lose_link("the RTDE connection closed")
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

    def _state_after_lapse(self) -> ControllerState:
        """The controller's state, read again for up to the watchdog book's STALE_READING_S while
        the feeding lapsed lately and the script still reads running: under load the package
        saying the watchdog stopped it can come that late, and a motion or a safety question
        sent to a stopped script is a fault, where a stopped script read as such is restarted."""
        st = self._state()
        deadline = time.monotonic() + STALE_READING_S + 0.1
        while st.program_running and self._watchdog.lapse_pending and time.monotonic() < deadline:
            liveness.check_in()  # this is the main loop, waiting: the kicker may feed meanwhile
            time.sleep(0.01)
            st = self._state()
        return st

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
            return (f"the safety mode is {safety_mode_name(st.safety_mode)}, not normal{self._safety_status()}: "
                    f"nothing moves until the teach pendant shows normal mode")
        if st.robot_mode != ControllerRobotMode.RUNNING:
            return (f"the arm is {robot_mode_name(st.robot_mode)}: power it on and release the brakes on the teach "
                    f"pendant")
        if not st.speed_scaling >= FULL_SPEED_SCALING:
            return (f"the speed slider is at {st.speed_scaling * 100:.0f} %: set the speed slider on the teach pendant to "
                    f"100 %")
        if self._tool_problem:
            return self._tool_problem
        if self._kinematics_problem:
            return self._kinematics_problem
        if self._ctrl is None or not st.program_running or not st.control_connected:
            return ("ur-rtde's control script is not running on the controller (stopped from the pendant, or after a "
                    "stop): unlock_protective_stop or connect again to start it")
        return ""

    def joint_positions(self) -> np.ndarray:
        return self._state().q.copy()

    def flange_pose(self) -> np.ndarray:
        """T_base_flange: the forward kinematics of the measured joints by the model fitted to
        this arm's controller at connect (``kinematics``), the one the planner is given too.
        Not the controller's TCP pose: that depends on its TCP setting."""
        return fk_dh(self.joint_positions(), self.kinematics)

    def check_report(self) -> CheckReport:
        """The controller as a person checks it before a run (reads only; moves nothing)."""
        st = self._state()
        s = self.settings
        lines = [f"controller:      {self.host}, model {self.robot_model}, serial {self.serial_number}, PolyScope "
                 f"{self.polyscope_version}"]
        lines.append(f"modes:           robot {robot_mode_name(st.robot_mode)}, safety {safety_mode_name(st.safety_mode)}, "
                     f"control script {'running' if st.program_running else 'not running'}")
        lines.append(f"speed slider:    {st.speed_scaling * 100:.0f} % (getSpeedScalingCombined; a motion needs 100 %)")
        if self._ctrl is not None:
            tcp = _vec(self._call(self._ctrl.getTCPOffset, timeout=COMMAND_TIMEOUT_S, what="getTCPOffset"), 6,
                       "getTCPOffset")
            lines.append(f"TCP offset:      {_fmt(tcp)} (push rod {_fmt(s.tcp_offset)})")
        payload = float(self._call(self._recv.getPayload, what="getPayload"))
        cog = _vec(self._call(self._recv.getPayloadCog, what="getPayloadCog"), 3, "getPayloadCog")
        lines.append(f"payload:         {payload:.3f} kg at {_fmt(cog)} m (push rod and camera {s.payload_mass:.3f} kg at "
                     f"{_fmt(s.payload_cog)} m)")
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
        if self._ctrl is not None and self._link is not None and self._kick_watchdog() is True:
            self._watchdog.fed()
        st = self._restart_after_watchdog(self._state_after_lapse())
        self._refuse_unless_ready(st)
        problems = trajectory_problems(trajectory, self.settings.limits, st.q, self.settings.start_tolerance)
        if problems:
            raise MotionRefused(f"UR5e: refused the trajectory before moving: {'; '.join(problems)}")
        self._check_safety_limits(trajectory)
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
            # The child is killed: its objects would reconnect, and one of them crashed the
            # process that held it while reconnecting.
            gap = self._watchdog.gap_s()
            if gap > self._watchdog.period_s:
                lost = RobotDisconnected(f"{lost} (nothing went to the controller for {gap:.2f} s, longer than the RTDE "
                                         f"watchdog's {self._watchdog.period_s:.2f} s: the watchdog stopped the control "
                                         f"script)")
            self._lose_link(str(lost))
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

    def touch(self, trajectory: JointTrajectory, force_n: float, max_speed: float = TOUCH_MAX_SPEED,
              T_flange_tip: np.ndarray | None = None) -> GuardStop | None:
        """A guarded descent onto a surface (the table touch-off): ``trajectory`` is run like
        any motion (every check of execute), its push segments guarded at ``force_n`` instead
        of push_guard_force, on each TCP force reading rather than the FORCE_WINDOW_S mean (a
        stiff surface's force rises within a window), so it ends at the first contact that
        reaches that force; the arm
        then backs off the way it came and holds. Returns that stop (its ``joints``: where the
        arm was when the force passed), or None when nothing was touched. Refused before
        moving (MotionRefused): a force outside (0, push_force_limit), or a tool point
        (``T_flange_tip``, the TCP by default) faster than ``max_speed`` (m/s, at most 10 mm/s)
        anywhere in the trajectory by this driver's own kinematics."""
        s = self.settings
        if not (isinstance(force_n, (int, float)) and math.isfinite(force_n) and 0.0 < force_n < s.push_force_limit):
            raise MotionRefused(f"UR5e: refused the touch before moving: its force must be in (0, "
                                f"{s.push_force_limit:g}) N (the push force limit), got {force_n!r}")
        if not (math.isfinite(max_speed) and 0.0 < max_speed <= TOUCH_MAX_SPEED):
            raise MotionRefused(f"UR5e: refused the touch before moving: its speed limit must be in (0, "
                                f"{TOUCH_MAX_SPEED * 1000:g}] mm/s, got {max_speed!r} m/s")
        T_tip = pose_to_matrix(s.tcp_offset) if T_flange_tip is None else np.asarray(T_flange_tip, dtype=float)
        P, t = np.asarray(trajectory.positions, dtype=float), np.asarray(trajectory.times, dtype=float)
        if len(t) >= 2 and np.all(np.isfinite(P)) and np.all(np.isfinite(t)):
            tips = np.array([(fk_dh(q, self.kinematics) @ T_tip)[:3, 3] for q in P])
            dt = np.diff(t)
            speeds = np.linalg.norm(np.diff(tips, axis=0), axis=1) / np.where(dt > 0, dt, np.inf)
            fastest = float(np.max(speeds))
            if fastest > max_speed * 1.001:
                raise MotionRefused(f"UR5e: refused the touch before moving: the tool point moves at up to "
                                    f"{fastest * 1000:.1f} mm/s, more than {max_speed * 1000:.1f} mm/s")
        self._guard_force = float(force_n)
        self._touch_tip = T_tip
        try:
            self.execute(trajectory)
        finally:
            self._guard_force = self._touch_tip = None
        return self.last_guard_stop

    def _check_safety_limits(self, trajectory: JointTrajectory) -> None:
        """Ask the controller whether its safety limits allow the trajectory's waypoints
        (``safety_check_indices``): isJointsWithinSafetyLimits of the joints and
        isPoseWithinSafetyLimits of the TCP there (the fitted kinematics, the push rod's TCP offset).
        OutsideSafetyLimits naming the first waypoint refused and which check refused it."""
        T_tcp = pose_to_matrix(self.settings.tcp_offset)
        t0 = time.monotonic()
        table = self.kinematics
        points = safety_check_indices(trajectory, SAFETY_CHECK_SPACING_S, T_tcp, table)
        self.last_safety_check = None
        for i in points:
            q = trajectory.positions[i]
            pose = matrix_to_pose(fk_dh(q, table) @ T_tcp)
            joints_ok, pose_ok = self.joints_within_safety_limits(q), self.pose_within_safety_limits(pose)
            if joints_ok and pose_ok:
                continue
            which = [name for name, ok in ((f"its joint limits (isJointsWithinSafetyLimits, joints "
                                            f"{' '.join(f'{math.degrees(v):.1f}' for v in q)} deg)", joints_ok),
                                           (f"its safety planes for the TCP (isPoseWithinSafetyLimits, TCP "
                                            f"{_fmt(pose)})", pose_ok)) if not ok]
            segment = f" ({trajectory.segments[i]})" if trajectory.segments else ""
            raise OutsideSafetyLimits(
                f"UR5e: refused the trajectory before moving: waypoint {i} at t = {trajectory.times[i]:.2f} s{segment} "
                f"is outside the controller's safety limits: {' and '.join(which)}; nothing moved")
        self.last_safety_check = SafetyCheck(len(points), len(trajectory.times), time.monotonic() - t0)

    def joints_within_safety_limits(self, q) -> bool:
        """The controller's isJointsWithinSafetyLimits(q) (its joint limits, and its planes for
        the TCP there); needs ur-rtde's control script running (one the RTDE watchdog stopped
        between motions is started again first, as before a motion)."""
        return self._ask_safety("isJointsWithinSafetyLimits", q)

    def pose_within_safety_limits(self, pose) -> bool:
        """The controller's isPoseWithinSafetyLimits(pose): a TCP pose [x, y, z, rx, ry, rz] in the
        base frame against its safety planes (and its reach)."""
        return self._ask_safety("isPoseWithinSafetyLimits", pose)

    def _ask_safety(self, what: str, values) -> bool:
        self._require_connected()
        if self._ctrl is not None:
            st = self._state_after_lapse()
            if self._watchdog_stopped(st):  # stopped between motions: not a fault, restart it
                self._restart_after_watchdog(st)
        fn = getattr(self._ctrl, what) if self._ctrl is not None else None
        if fn is None:
            raise RobotDisconnected(f"UR5e at {self.host}: cannot ask {what}: ur-rtde's control script is not running; "
                                    f"connect again")
        ok = self._call(fn, [float(x) for x in values], timeout=COMMAND_TIMEOUT_S, what=what)
        # ur-rtde answers False as well when its script did not take the command.
        if ok is not True and self._call(self._ctrl.isProgramRunning, what="isProgramRunning") is not True:
            self._raise_for_state(self._state(), f"while asking {what}")
            raise RobotDisconnected(f"UR5e at {self.host}: {what} was not answered (the control script stopped); "
                                    f"connect again")
        return ok is True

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

    def _stream(self, stream: ServoStream, q_final: np.ndarray) -> np.ndarray:
        s = self.settings
        period = s.period_s
        lag = max(int(round(SERVO_LOOKAHEAD_S / period)), 1)  # the arm trails the stream by ~lookahead
        last_stamp, last_change = None, time.monotonic()
        n = len(stream.times)
        k = 0
        late = 0
        max_cycle = max_follow = max_track = max_force = max_contact = 0.0
        settle_start = arrive_by = None
        t_start = time.monotonic()
        t_cycle = t_start
        st = None
        forces: collections.deque = collections.deque(maxlen=max(1, round(FORCE_WINDOW_S / period)))
        held_since = None  # a touch: since when (controller time) the stream waits at this point
        while True:
            liveness.check_in()  # every servo cycle: the main loop is alive (hardware.liveness)
            streaming = k < n
            q_cmd = stream.q[k] if streaming else q_final
            segment = stream.segments[min(k, n - 1)]
            ok, st = self._call(self._fn.cycle, [float(x) for x in q_cmd], k == 0, period, SERVO_LOOKAHEAD_S,
                                SERVO_GAIN, timeout=CYCLE_TIMEOUT_S, what="servoJ cycle")
            self._watchdog.seen(st.program_running)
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
            guard = self._guard_force if self._guard_force is not None else s.push_guard_force
            # A touch is judged on each reading: a stiff surface's force rises within a window.
            pressed = st.force if self._guard_force is not None else force
            if guard is not None and self.last_guard_stop is None and k < n and stream.in_push(k) and pressed > guard:
                # A jammed push: the stream ends here, no fault. The arm trails the points sent by
                # the servo's lookahead, and a stiff jam turns any further travel into force, so
                # the stream first goes back the way it came, point by point, as far as the arm
                # trails plus one force window (a path it has just travelled), and holds there,
                # checked as every cycle until it is still; the caller lifts it off.
                self.last_guard_stop = GuardStop(k * period + period, pressed, guard,
                                                 joints=tuple(float(v) for v in st.q))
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
            if self._touch_tip is not None and k < n and stream.in_push(k) and self.last_guard_stop is None:
                tip = self._touch_tip
                lead = float(np.linalg.norm((fk_dh(stream.q[k], self.kinematics) @ tip)[:3, 3]
                                            - (fk_dh(st.q, self.kinematics) @ tip)[:3, 3]))
                held_since = st.timestamp if held_since is None else held_since
                if lead > TOUCH_MAX_LEAD and st.timestamp - held_since < TOUCH_WAIT_S:
                    continue  # the same point again: the arm (or its reading) catches up first
                held_since = None
            k += 1
            if k <= n:
                continue
            if settle_start is None:  # the first cycle after the last point
                settle_start, arrive_by = now, st.timestamp + SERVO_LOOKAHEAD_S + ARRIVAL_MARGIN_S
            err = float(np.max(np.abs(st.q - q_final)))
            if err < SETTLE_TOLERANCE and (float(np.max(np.abs(st.qd))) < SETTLE_SPEED or st.timestamp > arrive_by):
                break
            if st.timestamp > arrive_by:
                j = int(np.argmax(np.abs(st.q - q_final)))
                raise ProtectiveStop(
                    f"UR5e: the arm did not reach the end of the motion: {math.degrees(err):.2f} deg from it on "
                    f"{JOINT_NAMES[j]} {SERVO_LOOKAHEAD_S + ARRIVAL_MARGIN_S:.2f} s (controller time) after the last "
                    f"point (tolerance {math.degrees(SETTLE_TOLERANCE):.2f} deg): it is held back (blocked, or the "
                    f"speed slider on the teach pendant is below 100 %); stopped")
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
        if not st.speed_scaling >= FULL_SPEED_SCALING:
            raise ProtectiveStop(f"UR5e: the speed slider dropped to {st.speed_scaling * 100:.0f} % at {where}; stopped: set the "
                                 f"speed slider on the teach pendant to 100 %, then unlock_protective_stop(confirm=True)")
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
            raise EmergencyStop(f"UR5e: emergency stop {where}{self._safety_status()}: release the button, power on and "
                                f"release the brakes on the teach pendant, then connect again")
        if st.protective_stop or st.safety_mode == SafetyMode.PROTECTIVE_STOP:
            raise ProtectiveStop(f"UR5e: the controller raised a protective stop {where}: look at the cell, remove the "
                                 f"cause, then unlock_protective_stop(confirm=True)")
        if st.safety_mode != SafetyMode.NORMAL:
            raise ProtectiveStop(f"UR5e: the safety system left normal mode ({safety_mode_name(st.safety_mode)}) "
                                 f"{where}{self._safety_status()}; stopped: see the teach pendant")
        if st.robot_mode != ControllerRobotMode.RUNNING:
            raise ProtectiveStop(f"UR5e: the arm went to {robot_mode_name(st.robot_mode)} {where}; stopped: power on "
                                 f"and release the brakes on the teach pendant")
        if not st.program_running and self._watchdog.fired:
            raise HardwareFault(f"UR5e at {self.host}: {self._watchdog_stop_line()} {where}; the controller stopped the "
                                f"arm: this process was frozen or stalled; look at the cell, then run again")
        if not st.program_running:
            raise RobotDisconnected(f"UR5e at {self.host}: ur-rtde's control script stopped on the controller {where} "
                                    f"(Stop pressed on the pendant, or another program started); connect again")

    def _safety_status(self) -> str:
        """The dashboard's ``safetystatus``, named and explained (PolyScope 5's 12 and 13 are
        only told there: the RTDE safety mode calls both a safeguard stop), for a fault line:
        ' (safetystatus SYSTEM_THREE_POSITION_ENABLING_STOP (13): ...)'; "" when the dashboard
        does not answer (the line goes out anyway)."""
        if self._dash is None:
            return ""
        try:
            reply = self._call(self._dash.safetystatus, what="DashboardClient.safetystatus")
        except HardwareFault:
            return ""
        status = safety_status_from_dashboard(reply)
        return f" (safetystatus {describe_safety_status(status) if status is not None else repr(str(reply))})"

    def _why_refused(self) -> str:
        try:
            st = self._read()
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
                triggered = self._read().protective_stop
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
        if self._ctrl is None or self._link is None or not self._link.alive:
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
