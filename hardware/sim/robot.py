"""TwinRobot: the UR5e twin behind the Robot interface.

Trajectories are followed by the model's position actuators with real contact physics, so
objects move when pushed and the arm can be blocked. Like the real controller it raises a
protective stop when a contact force on the arm or tool passes the limit; the fingertip
pushing objects is the intended contact and is not counted, but the fingertip pressing on
the table or a wall is.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import mujoco
import numpy as np

from hardware.errors import MotionRefused, ProtectiveStop, RobotDisconnected
from hardware.liveness import check_in
from hardware.preconditions import trajectory_problems
from hardware.sim.contact import robot_contacts
from hardware.types import (
    FORCE_WINDOW_S,
    DeviceIdentity,
    GuardStop,
    JointLimits,
    JointTrajectory,
    RobotMode,
    RobotStatus,
)

# Physics steps between two contact-force checks (and fingertip tracking samples).
_CHECK_EVERY = 5


@dataclass(frozen=True, kw_only=True)
class TwinRobotSettings:
    """Everything the twin arm's driver needs; built from the config in one place
    (tso_app.cell). Units: N, s, radians."""

    force_limit: float  # protective stop above this contact force (config [safety] contact_force_limit)
    # protective stop above this force of the tool's pushing end on scene objects (a real arm's
    # TCP force limit while pushing: [safety] push_force_limit)
    push_force_limit: float
    # a push segment whose pushing force (the same mean) passes this ends there, no fault: the
    # arm stops and holds, execute() returns, last_guard_stop says so ([safety] push_guard_force;
    # None: no guard, the protective stop only)
    push_guard_force: float | None
    settle_time: float  # objects come to rest this long after a motion, at most ([sim])
    limits: JointLimits  # what execute() accepts ([safety] speeds, the UR5e's joint range)
    start_tolerance: float  # first trajectory point vs the measured joints ([robot])

    def __post_init__(self) -> None:
        for name in ("force_limit", "push_force_limit", "settle_time", "start_tolerance"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"TwinRobotSettings.{name} must be finite and >= 0, got {v!r}")
        if self.force_limit <= 0 or self.push_force_limit <= 0:
            raise ValueError("TwinRobotSettings.force_limit and push_force_limit must be > 0")
        g = self.push_guard_force
        if g is not None and not (isinstance(g, (int, float)) and math.isfinite(g) and 0 < g < self.push_force_limit):
            raise ValueError(f"TwinRobotSettings.push_guard_force must be None or a finite number in (0, "
                             f"push_force_limit = {self.push_force_limit:g}), got {g!r}")


class TwinRobot:
    """Implements hardware.Robot on the arm-mode twin.

    `faults` lets tests exercise fault handling: {"disconnect_after": n} drops the connection
    during the (n+1)-th execute (half-way through it); {"protective_stop_after": n} makes the
    (n+1)-th execute end in a protective stop half-way through, as a collision would.
    """

    def __init__(self, source, settings: TwinRobotSettings, faults: dict | None = None):
        self._source = source
        self.settings = settings
        self.force_limit = settings.force_limit
        self.settle_time = settings.settle_time
        self.faults = dict(faults or {})
        self._connected = False
        self._mode = RobotMode.DISCONNECTED
        self._message = ""
        self.executions = 0
        self.max_contact_force = 0.0
        self.max_push_force = 0.0  # the pushing end on scene objects (N)
        self.last_tracking: list[tuple[float, np.ndarray]] = []  # (t, fingertip in table frame)
        self.last_guard_stop: GuardStop | None = None  # how the last execute() ended a push early

    @property
    def world(self):
        return getattr(self._source, "world", self._source)

    @property
    def identity(self) -> DeviceIdentity:
        """The twin's own: the same keys as a real arm's, so a record always has them."""
        return DeviceIdentity("robot", "UR5e twin", "", f"MuJoCo {mujoco.__version__}")

    # ---- Robot interface ----------------------------------------------------------------
    def connect(self) -> None:
        self._connected = True
        self._mode = RobotMode.IDLE
        self._message = ""

    def status(self) -> RobotStatus:
        return RobotStatus(
            connected=self._connected,
            mode=self._mode,
            protective_stop=self._mode == RobotMode.PROTECTIVE_STOP,
            emergency_stop=self._mode == RobotMode.EMERGENCY_STOP,
            message=self._message,
        )

    def _ids(self):
        w = self.world
        if getattr(self, "_ids_model", None) is not id(w.model):
            ids = w.arm_joint_ids()
            self._qadr = w.model.jnt_qposadr[ids]
            self._dadr = w.model.jnt_dofadr[ids]
            self._ids_model = id(w.model)
            site = mujoco.mj_name2id(w.model, mujoco.mjtObj.mjOBJ_SITE, "flange")
            self._flange_site = site
            self._tip_site = mujoco.mj_name2id(w.model, mujoco.mjtObj.mjOBJ_SITE, "fingertip")
        return self._qadr

    def joint_positions(self) -> np.ndarray:
        self._require_connected()
        return self.world.data.qpos[self._ids()].copy()

    def flange_pose(self) -> np.ndarray:
        self._require_connected()
        self._ids()
        d = self.world.data
        T = np.eye(4)
        T[:3, :3] = d.site_xmat[self._flange_site].reshape(3, 3)
        T[:3, 3] = d.site_xpos[self._flange_site]
        return T

    def fingertip_position(self) -> np.ndarray:
        """Fingertip centre in the table frame (twin only: ground truth)."""
        self._ids()
        w = self.world
        p = w.data.site_xpos[self._tip_site]
        return w.T_table_base[:3, :3] @ p + w.T_table_base[:3, 3]

    def execute(self, trajectory: JointTrajectory) -> np.ndarray:
        """Follow the trajectory; refuses (MotionRefused, nothing moves) one that does not
        start at the measured joints or breaks the limits this driver was built with."""
        self._require_connected()
        if self._mode in (RobotMode.PROTECTIVE_STOP, RobotMode.EMERGENCY_STOP):
            raise ProtectiveStop(f"twin robot: in {self._mode.value}; clear it before moving")
        problems = trajectory_problems(trajectory, self.settings.limits, self.joint_positions(),
                                       self.settings.start_tolerance)
        if problems:
            raise MotionRefused("twin robot: refused the trajectory before moving: " + "; ".join(problems))
        w = self.world
        m, d = w.model, w.data
        qadr = self._ids()
        dt = m.opt.timestep
        n = int(np.ceil(trajectory.duration / dt))
        fault_at = None
        for kind in ("disconnect_after", "protective_stop_after"):
            if kind in self.faults and self.executions == self.faults[kind]:
                fault_at = (kind, n // 2)
        self.executions += 1
        self._mode = RobotMode.RUNNING
        self.last_tracking = []
        self.last_guard_stop = None
        guard = self.settings.push_guard_force
        from hardware.ur5e.model import ACTUATOR_LAG_S

        window: deque[float] = deque(maxlen=max(1, int(round(FORCE_WINDOW_S / dt))))
        # per trajectory point, as segment_at indexes them: whether it is in a contact segment
        contact_at = trajectory.in_contact()
        push_at = trajectory.in_push()
        last = len(contact_at) - 1
        # The whole reference at once (the same numbers as sampling it step by step): velocity
        # feed-forward, as a real servo loop has, since a pure position servo trails a moving
        # reference by damping/kp seconds.
        ts = np.arange(1, n + 1) * dt
        q_ref = trajectory.sample_many(ts)
        qd_ref = (trajectory.sample_many(ts + dt) - q_ref) / dt
        ctrl = q_ref + ACTUATOR_LAG_S * qd_ref
        seg = np.minimum(np.searchsorted(trajectory.times, ts), last)
        nq = len(qadr)
        for k in range(1, n + 1):
            check_in()  # the servo loop is the main loop's (hardware.liveness)
            t = k * dt
            d.ctrl[:nq] = ctrl[k - 1]
            mujoco.mj_step(m, d)
            if fault_at is not None and k >= fault_at[1]:
                self.stop()
                if fault_at[0] == "disconnect_after":
                    self._connected = False
                    self._mode = RobotMode.DISCONNECTED
                    self._message = "connection lost (injected fault)"
                    raise RobotDisconnected("twin robot: connection to the controller lost during a motion (injected fault)")
                self._protective_stop(f"protective stop during the motion (injected fault) at t = {t:.2f} s")
            check = k % _CHECK_EVERY == 0
            i = int(seg[k - 1])
            contact = contact_at[i]
            if not contact:
                window.clear()
                if not check:
                    continue
            f, what, fp, what_p = robot_contacts(w)
            if check:
                self.last_tracking.append((t, self.fingertip_position(), trajectory.segment_at(t) == "push"))
                self.max_contact_force = max(self.max_contact_force, f)
                if f > self.force_limit:
                    self.stop()
                    self._protective_stop(f"protective stop: {f:.1f} N contact between {what} (limit {self.force_limit:.0f} N)")
            # The pushing end on objects, judged as the real arm judges its TCP force while pushing:
            # the mean over the last FORCE_WINDOW_S, at every step of a contact segment.
            if contact:
                window.append(fp)
                mean = sum(window) / len(window)
                self.max_push_force = max(self.max_push_force, mean)
                if mean > self.settings.push_force_limit:
                    self.stop()
                    self._protective_stop(f"protective stop: {mean:.1f} N push ({FORCE_WINDOW_S * 1e3:.0f} ms mean) "
                                          f"between {what_p} (limit {self.settings.push_force_limit:.0f} N)")
                if guard is not None and push_at[i] and mean > guard:
                    # A jammed push: stop here and hold; the caller lifts the arm off.
                    self.stop()
                    self.last_guard_stop = GuardStop(t, mean, guard, what_p)
                    return d.qpos[qadr].copy()
        # Let the objects come to rest while the arm holds the final pose.
        mujoco.mj_step(m, d, nstep=max(1, int(round(self.settle_time / dt))))
        self._mode = RobotMode.IDLE
        return d.qpos[qadr].copy()

    def stop(self) -> None:
        if not self._connected or not getattr(self._source, "has_scene", True):
            return  # nothing to stop: not connected, or the twin holds no scene yet
        w = self.world
        qadr = self._ids()
        w.data.ctrl[: len(qadr)] = w.data.qpos[qadr]
        w.data.qvel[self._dadr] = 0.0
        if self._mode == RobotMode.RUNNING:
            self._mode = RobotMode.IDLE

    def disconnect(self) -> None:
        self.stop()
        self._connected = False
        self._mode = RobotMode.DISCONNECTED

    # ---- twin-only helpers ----------------------------------------------------------------
    def clear_protective_stop(self) -> None:
        if self._mode == RobotMode.PROTECTIVE_STOP:
            self._mode = RobotMode.IDLE
            self._message = ""

    def _protective_stop(self, message: str) -> None:
        self._mode = RobotMode.PROTECTIVE_STOP
        self._message = message
        raise ProtectiveStop("twin robot: " + message)

    def _require_connected(self) -> None:
        if not self._connected:
            raise RobotDisconnected("twin robot: not connected")
