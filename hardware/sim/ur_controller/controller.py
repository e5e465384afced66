"""The emulated UR controller's state and its control cycle (2 ms, as an e-Series).

Each cycle: the control program takes the client's registers (``script.ControlScript``), the
joint reference advances (``reference.JointReference``), the twin arm steps toward it
(``arm.TwinArm``), and the safety system judges the contacts: any robot contact above the force
limit is a protective stop (the rule of ``hardware.sim.robot.TwinRobot``). Then the cycle's
output values are published for every RTDE client. All of it under one lock, which the
network threads take to write registers, answer the dashboard or serve the side channel.

Every cycle is also written to a log (``CycleLog``, the last ``LOG_CYCLES`` of them): the
controller time, the command the program took, the joint target it was given, the reference
it commanded, the measured joints, how many input packages had arrived, the TCP force the
clients are sent, the worst robot contact force, the safety mode, the speed slider, whether the
program ran after the cycle and the wall time since the cycle before. Tests judge the
real-time behaviour in controller time with it, whatever the host's load did to wall time.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque

import numpy as np

from hardware.sim.scene import SceneSpec
from hardware.sim.ur_controller.arm import TwinArm
from hardware.sim.ur_controller.faults import Fault, SafetyState
from hardware.sim.ur_controller.reference import JointReference
from hardware.sim.ur_controller.script import CMD, STATE, ControlScript
from hardware.sim.ur_controller.settings import CONTROL_PERIOD_S, EmulatorSettings
from hardware.ur5e.codes import ControllerRobotMode, RobotStatusBit, RuntimeState
from hardware.ur5e.dh import JOINT_LOWER, JOINT_UPPER, MAX_JOINT_SPEED, fk_dh
from hardware.ur5e.pose import matrix_to_pose, pose_to_matrix

# joint_mode values (RTDE guide): running / powered off.
_JOINT_RUNNING, _JOINT_POWER_OFF = 253, 239
_ZEROS6 = (0.0,) * 6
# Cycles kept in the log: 60 s of controller time.
LOG_CYCLES = 30000


class CycleLog:
    """The last ``LOG_CYCLES`` control cycles, one row each: (controller time at the end of
    the cycle, command code taken, joint target, reference, measured joints, input packages
    received so far, |TCP force| published (N), worst robot contact force (N), safety mode, speed
    slider, program running after the cycle, wall time since the cycle before (s))."""

    def __init__(self):
        self._rows: deque = deque(maxlen=LOG_CYCLES)

    def add(self, t: float, cmd: int, target, reference, q, packages: int, tcp_force: float, contact_force: float,
            safety_mode: int, speed_slider: float, running: bool = False, wall_s: float = CONTROL_PERIOD_S) -> None:
        self._rows.append((t, cmd, tuple(target), tuple(reference), tuple(q), packages, tcp_force, contact_force,
                           safety_mode, speed_slider, running, wall_s))

    def since(self, t0: float) -> dict:
        """Every row with a time after t0, as columns (plain lists, for JSON)."""
        rows = [r for r in self._rows if r[0] > t0]
        names = ("time", "command", "target", "reference", "joints", "packages", "tcp_force", "contact_force",
                 "safety_mode", "speed_slider", "running", "wall_s")
        return {n: [r[i] for r in rows] for i, n in enumerate(names)}


class Controller:
    def __init__(self, settings: EmulatorSettings):
        self.settings = settings
        self.lock = threading.RLock()
        self.arm = TwinArm(settings)
        self.reference = JointReference(self.arm.q(), JOINT_LOWER, JOINT_UPPER, MAX_JOINT_SPEED)
        self.safety = SafetyState()
        self.script = ControlScript(self)
        self.inputs: dict = {}
        self.outputs: dict = {STATE: 0}
        self.force_limit = float(settings.force_limit)  # the side channel may change it
        self.unlock_delay_s = float(settings.unlock_delay_s)
        self.tcp_offset = np.asarray(settings.tcp_offset, dtype=float)
        self.payload_mass = float(settings.payload_mass)
        self.payload_cog = np.asarray(settings.payload_cog, dtype=float)
        self.speed_slider = float(settings.speed_slider)  # the side channel may move it
        self.safety_joint_min = np.asarray(settings.safety_joint_min, dtype=float)
        self.safety_joint_max = np.asarray(settings.safety_joint_max, dtype=float)
        self.safety_plane = None if settings.safety_plane is None else np.asarray(settings.safety_plane, dtype=float)
        self.dh_table = settings.dh_table  # the arm's own kinematics (nominal + its calibration)
        self._ft_offset = np.zeros(6)
        self.cycles = 0
        self.max_contact_force = 0.0
        self.max_tcp_force = 0.0
        self.programs_started = 0
        self.input_packages = 0  # input data packages written, all clients
        self.log = CycleLog()
        self.values: dict = {}
        self.set_version(settings.controller_version)
        self.serial_number = settings.serial_number
        self.robot_model = settings.robot_model
        self._publish(np.zeros(6))

    def set_version(self, v) -> None:
        """The software version the dashboard claims (PolyScope 5.15.0.0 by default)."""
        v = tuple(int(x) for x in v)
        if len(v) != 4:
            raise ValueError(f"a controller version has 4 numbers, got {v}")
        self.version_text = f"URSoftware {v[0]}.{v[1]}.{v[2]}.{v[3]} (Jan 01 2024)"

    # ---- time ------------------------------------------------------------------------------
    @property
    def now(self) -> float:
        """Controller time, s: one control period per cycle."""
        return self.cycles * CONTROL_PERIOD_S

    # ---- the cycle --------------------------------------------------------------------------
    def cycle(self, wall_s: float = CONTROL_PERIOD_S) -> dict:
        """One control cycle, ``wall_s`` of wall time after the one before; returns the output
        values the RTDE clients get for it. (The RTDE watchdogs count that time, at most one
        period: a loop catching up runs cycles back to back, and no package could come in
        between.)"""
        with self.lock:
            stops = self.script.watchdogs.stops
            self.script.tick(self.inputs, self.outputs, wall_s)
            if self.script.watchdogs.stops != stops:
                print(f"ur-emulator: t = {self.now:.3f} s: {self.script.messages[-1]}", file=sys.stderr, flush=True)
            if self.safety.may_move:
                self.reference.advance(CONTROL_PERIOD_S, self.speed_slider)
            self.arm.step(self.reference.q, self.reference.qd, self.settings.steps_per_cycle)
            force, what = self.arm.worst_contact()
            self.max_contact_force = max(self.max_contact_force, force)
            if force > self.force_limit:
                self.safety_stop(f"{force:.1f} N contact between {what} (limit {self.force_limit:g} N)")
            self.cycles += 1
            tcp = self.arm.tcp_pose(self.tcp_offset)
            self._publish(tcp)
            ref = self.reference
            self.log.add(self.now, int(self.inputs.get(CMD, 0)) if self.script.running else 0,
                         ref.target, ref.q, self.arm.q(), self.input_packages, self.values["tcp_force_scalar"], force,
                         int(self.safety.mode), self.speed_slider, self.script.running, wall_s)
            return self.values

    def _publish(self, tcp: np.ndarray) -> None:
        raw = self.arm.tool_wrench(tcp[:3])
        wrench = raw - self._ft_offset
        self.max_tcp_force = max(self.max_tcp_force, float(np.linalg.norm(wrench[:3])))
        s = self.safety
        powered = s.robot_mode >= ControllerRobotMode.POWER_ON
        status = (int(powered) << RobotStatusBit.POWER_ON) | (int(self.script.running) << RobotStatusBit.PROGRAM_RUNNING)
        joint_mode = _JOINT_RUNNING if s.robot_mode == ControllerRobotMode.RUNNING else _JOINT_POWER_OFF
        values = {
            "timestamp": self.now,
            "actual_q": tuple(self.arm.q()), "actual_qd": tuple(self.arm.qd()),
            "target_q": tuple(self.reference.q), "target_qd": tuple(self.reference.qd),
            "actual_TCP_pose": tuple(tcp), "target_TCP_pose": tuple(tcp),
            "actual_TCP_force": tuple(wrench), "ft_raw_wrench": tuple(raw),
            "tcp_force_scalar": float(np.linalg.norm(wrench[:3])),
            "robot_mode": int(s.robot_mode), "joint_mode": (joint_mode,) * 6,
            "safety_mode": int(s.mode), "safety_status": int(s.status),
            "runtime_state": int(RuntimeState.PLAYING if self.script.running else RuntimeState.STOPPED),
            "robot_status_bits": status, "safety_status_bits": s.status_bits,
            "speed_scaling": 1.0, "target_speed_fraction": self.speed_slider,
            "payload": self.payload_mass, "payload_cog": tuple(self.payload_cog), "payload_inertia": _ZEROS6,
            "actual_main_voltage": 48.0, "actual_robot_voltage": 48.0 if powered else 0.0,
            "joint_temperatures": (30.0,) * 6, "actual_execution_time": 0.2,
        }
        values.update(self.outputs)
        values.update(self.inputs)
        self.values = values

    # ---- safety --------------------------------------------------------------------------
    def safety_stop(self, reason: str) -> None:
        """A protective stop by the safety system: the arm holds, the program stops."""
        # Wall time: the unlock delay is a person's wait, whatever the loop's pace.
        if self.safety.protective_stop(time.monotonic(), reason):
            self._halt(f"protective stop: {reason}")

    def _halt(self, why: str) -> None:
        self.arm.brake()
        self.reference.reset(self.arm.q())
        self.script.stop(why)

    def inject(self, fault: Fault, reason: str = "") -> None:
        with self.lock:
            why = reason or f"{fault.value} (injected)"
            self.safety.inject(fault, time.monotonic(), why)
            if fault is Fault.PROTECTIVE_STOP or fault is Fault.EMERGENCY_STOP:
                self._halt(f"{fault.value.replace('_', ' ')}: {why}")

    def clear(self, fault: Fault) -> None:
        with self.lock:
            self.safety.clear(fault)

    # ---- what the program and the dashboard ask ------------------------------------------------
    def zero_ft_sensor(self) -> None:
        self._ft_offset = self.arm.tool_wrench(self.arm.tcp_pose(self.tcp_offset)[:3])

    def set_payload(self, mass: float, cog: np.ndarray) -> None:
        self.payload_mass, self.payload_cog = float(mass), np.asarray(cog, dtype=float)

    def pose_within_safety_limits(self, pose: np.ndarray) -> bool:
        """is_within_safety_limits(pose): the TCP pose [x, y, z, rx, ry, rz] on the safety plane's
        allowed side (the plane is all this controller judges of a pose)."""
        pose = np.asarray(pose, dtype=float)
        if pose.shape != (6,) or not np.all(np.isfinite(pose)):
            return False
        return self.safety_plane is None or float(self.safety_plane[:3] @ pose[:3]) >= float(self.safety_plane[3])

    def joints_within_safety_limits(self, q: np.ndarray) -> bool:
        """is_within_safety_limits(q): every joint within its safety range, and the TCP there
        (the controller's forward kinematics, its TCP setting) within the plane."""
        q = np.asarray(q, dtype=float)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            return False
        if np.any(q < self.safety_joint_min) or np.any(q > self.safety_joint_max):
            return False
        return self.pose_within_safety_limits(self.forward_kinematics(q, self.tcp_offset))

    def forward_kinematics(self, q: np.ndarray | None = None, tcp_offset: np.ndarray | None = None) -> np.ndarray:
        """get_forward_kin(q, tcp): the TCP pose [x, y, z, rx, ry, rz] at joints q (the actual
        ones by default) with the TCP offset ``tcp_offset`` (the active one by default), by the
        arm's own calibrated kinematics."""
        q = self.arm.q() if q is None else np.asarray(q, dtype=float)
        tcp = self.tcp_offset if tcp_offset is None else np.asarray(tcp_offset, dtype=float)
        return matrix_to_pose(fk_dh(q, self.dh_table) @ pose_to_matrix(tcp))

    def trigger_protective_stop(self, reason: str) -> None:
        self.safety_stop(reason)

    @property
    def program_running(self) -> bool:
        return self.script.running

    def start_program(self) -> bool:
        """A control program arrived on the script port: run it if the controller can."""
        with self.lock:
            if not self.safety.remote_control or not self.safety.may_move:
                return False
            self.script.stop("replaced by a new program")
            self.reference.reset(self.arm.q())
            self.script.start(self.outputs)
            self.programs_started += 1
            return True

    def stop_program(self, why: str) -> None:
        with self.lock:
            if self.script.running:
                self.reference.stop(10.0)
            self.script.stop(why)

    def unlock_protective_stop(self) -> str:
        with self.lock:
            return self.safety.unlock(time.monotonic(), self.unlock_delay_s)

    def power(self, on: bool) -> None:
        with self.lock:
            if on and self.safety.robot_mode < ControllerRobotMode.IDLE:
                self.safety.robot_mode = ControllerRobotMode.IDLE
            elif not on:
                self.safety.robot_mode = ControllerRobotMode.POWER_OFF
                self._halt("powered off from the dashboard")

    def release_brakes(self) -> None:
        with self.lock:
            self.safety.robot_mode = ControllerRobotMode.RUNNING

    def write_inputs(self, values: dict) -> None:
        with self.lock:
            self.inputs.update(values)
            self.input_packages += 1
            self.script.watchdogs.updated(values)

    # ---- the side channel ----------------------------------------------------------------
    @property
    def moving(self) -> bool:
        return not self.reference.at_rest

    def load_scene(self, scene: SceneSpec, joints: np.ndarray | None) -> None:
        with self.lock:
            q = self.arm.q() if joints is None else np.asarray(joints, dtype=float)
            self.arm.load_scene(scene, q)
            self.reference.reset(q)
            self.max_contact_force = self.max_tcp_force = 0.0
            self._publish(self.arm.tcp_pose(self.tcp_offset))

    def set_joints(self, q: np.ndarray) -> None:
        with self.lock:
            self.arm.set_joints(q)
            self.reference.reset(q)
            self._publish(self.arm.tcp_pose(self.tcp_offset))

    def state(self) -> dict:
        with self.lock:
            s = self.safety
            return {
                "time": self.now,
                "sim_time": self.arm.time(),
                "joints": [float(x) for x in self.arm.q()],
                "joint_velocities": [float(x) for x in self.arm.qd()],
                "reference": [float(x) for x in self.reference.q],
                "reference_mode": self.reference.mode,
                "T_base_flange": self.arm.T_base_flange().tolist(),
                "tcp_force": [float(x) for x in self.values["actual_TCP_force"]],
                "max_contact_force": self.max_contact_force,
                "max_tcp_force": self.max_tcp_force,
                "objects": self.arm.objects(),
                "scene_env": self.arm.scene.env, "scene_seed": self.arm.scene.seed,
                "safety_mode": int(s.mode), "robot_mode": int(s.robot_mode),
                "remote_control": s.remote_control, "faults": s.active(), "reason": s.reason,
                "protective_stops": s.protective_stops,
                "program_running": self.script.running, "programs_started": self.programs_started,
                "commands": dict(self.script.counts), "messages": list(self.script.messages),
                "tcp_offset": [float(x) for x in self.tcp_offset], "payload_mass": self.payload_mass,
                "force_limit": self.force_limit, "unlock_delay_s": self.unlock_delay_s,
                "speed_slider": self.speed_slider,
                "watchdog": self.script.watchdogs.state(),
            }
