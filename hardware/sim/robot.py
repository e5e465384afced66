"""TwinRobot: the UR5e twin behind the Robot interface.

Trajectories are followed by the model's position actuators with real contact physics, so
objects move when pushed and the arm can be blocked. Like the real controller it raises a
protective stop when a contact force on the arm or tool passes the limit; the fingertip
pushing objects is the intended contact and is not counted, but the fingertip pressing on
the table or a wall is.
"""

from __future__ import annotations

import mujoco
import numpy as np

from hardware.errors import ProtectiveStop, RobotDisconnected
from hardware.types import JointTrajectory, RobotMode, RobotStatus


class TwinRobot:
    """Implements hardware.Robot on the arm-mode twin.

    `faults` lets tests exercise fault handling: {"disconnect_after": n} drops the connection
    during the (n+1)-th execute (half-way through it); {"protective_stop_after": n} makes the
    (n+1)-th execute end in a protective stop half-way through, as a collision would.
    """

    def __init__(self, source, force_limit: float = 12.0, settle_time: float = 0.3,
                 check_every: int = 5, faults: dict | None = None):
        self._source = source
        self.force_limit = force_limit
        self.settle_time = settle_time
        self.check_every = check_every
        self.faults = dict(faults or {})
        self._connected = False
        self._mode = RobotMode.DISCONNECTED
        self._message = ""
        self.executions = 0
        self.max_contact_force = 0.0
        self.last_tracking: list[tuple[float, np.ndarray]] = []  # (t, fingertip in table frame)
        self._force = np.zeros(6)

    @property
    def world(self):
        return getattr(self._source, "world", self._source)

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
        self._require_connected()
        if self._mode in (RobotMode.PROTECTIVE_STOP, RobotMode.EMERGENCY_STOP):
            raise ProtectiveStop(f"twin robot: in {self._mode.value}; clear it before moving")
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
        seg_names = trajectory.segments
        from hardware.ur5e.model import ACTUATOR_LAG_S

        for k in range(1, n + 1):
            t = k * dt
            # Velocity feed-forward, as a real servo loop has: a pure position servo trails a
            # moving reference by damping/kp seconds.
            q_ref = trajectory.sample(t)
            qd_ref = (trajectory.sample(t + dt) - q_ref) / dt
            d.ctrl[: len(qadr)] = q_ref + ACTUATOR_LAG_S * qd_ref
            mujoco.mj_step(m, d)
            if fault_at is not None and k >= fault_at[1]:
                self.stop()
                if fault_at[0] == "disconnect_after":
                    self._connected = False
                    self._mode = RobotMode.DISCONNECTED
                    self._message = "connection lost (injected fault)"
                    raise RobotDisconnected("twin robot: connection to the controller lost during a motion (injected fault)")
                self._protective_stop(f"protective stop during the motion (injected fault) at t = {t:.2f} s")
            if k % self.check_every == 0:
                pushing = bool(seg_names) and seg_names[min(int(np.searchsorted(trajectory.times, t)), len(seg_names) - 1)] == "push"
                self.last_tracking.append((t, self.fingertip_position(), pushing))
                f, what = self._worst_contact()
                self.max_contact_force = max(self.max_contact_force, f)
                if f > self.force_limit:
                    self.stop()
                    self._protective_stop(f"protective stop: {f:.1f} N contact between {what} (limit {self.force_limit:.0f} N)")
        # Let the objects come to rest while the arm holds the final pose.
        mujoco.mj_step(m, d, nstep=max(1, int(round(self.settle_time / dt))))
        self._mode = RobotMode.IDLE
        return d.qpos[qadr].copy()

    def stop(self) -> None:
        if not self._connected:
            return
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

    def _worst_contact(self) -> tuple[float, str]:
        """Largest normal force of a contact involving the robot, except fingertip on an object."""
        w = self.world
        m, d = w.model, w.data
        robot = w.robot_geom_set
        objects = w.object_geom_set
        worst, what = 0.0, ""
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = c.geom1, c.geom2
            if g1 not in robot and g2 not in robot:
                continue
            if (g1 == w.fingertip_geom and g2 in objects) or (g2 == w.fingertip_geom and g1 in objects):
                continue
            mujoco.mj_contactForce(m, d, i, self._force)
            f = abs(self._force[0])
            if f > worst:
                n1 = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g1)
                n2 = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g2)
                worst, what = f, f"{n1} and {n2}"
        return worst, what
