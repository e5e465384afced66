"""What the UR controller emulator is built with; travels to its process as JSON.

The cell and arm values are the twin's (table pose and size, push rod, wrist camera, home
joints, physics step); the rest describes the emulated controller: its protective-stop
force limit, the TCP offset and payload it is configured with (what a driver reads back and
checks against its own push rod), the ports it serves, the software version it claims, and
how long after a protective stop it refuses an unlock (5 s on a real e-Series).

Its pendant's speed slider (``speed_slider``, 0..1, 1 = 100 %) scales the progress of every
motion as a controller's does: a servoj stream is followed at that fraction of its speed (the
arm falls behind, and arrives late), a movej takes 1/slider as long. The controller publishes
it as ``target_speed_fraction``; ``speed_scaling`` (its trajectory limiter's own slowing) stays
1.0, so ur-rtde's ``getSpeedScalingCombined`` (their product) reads the slider.

Its safety configuration, what ``is_joints_within_safety_limits`` and
``is_pose_within_safety_limits`` judge (no call returns the limits themselves):

- ``safety_joint_min`` / ``safety_joint_max``: each joint's position range, rad (a real
  controller's Installation > Safety > Joints). Default: the UR5e's whole range, +-2 pi.
- ``safety_plane``: one plane ``(nx, ny, nz, d)`` in the base frame, ``n`` a unit normal: the
  TCP (the controller's TCP setting on the flange) must stay where ``n . p >= d`` (the side the
  normal points to). None: no plane. ``tso_app.cell.ur_emulator_settings`` puts it below the
  table top, the plane a cell's integrator sets so that the tool never digs into the table.

A pose is judged by the plane only (no reachability or orientation limits); joints by their
ranges and by the plane for the TCP there (the controller's own forward kinematics), as a
controller checks the pose the joints give.

Its arm's kinematic calibration, ``dh_delta_a`` / ``dh_delta_d`` (m), ``dh_delta_alpha`` /
``dh_delta_theta`` (rad), six values each (UR's four calibration terms, zero by default):
the arm the twin moves is the nominal DH table plus them, and the controller's forward
kinematics (``get_forward_kin``, the TCP pose it publishes, its safety checks) is that arm's.
A client is never told them, as a real controller's calibration file is not on RTDE.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from typing import NamedTuple

import numpy as np

from hardware.ur5e.dh import JOINT_LOWER, JOINT_UPPER, UR5E_DH, DHDeltas, DHLink, calibrated_table

# The control cycle of an e-Series controller: RTDE and the servo loop run at 500 Hz.
CONTROL_PERIOD_S = 0.002


class Ports(NamedTuple):
    """TCP ports. ur-rtde's are fixed (the library has no setting for them); the side
    channel's is this emulator's own."""

    rtde: int = 30004
    dashboard: int = 29999
    script: int = 30003
    side: int = 30100


@dataclass(frozen=True, kw_only=True)
class EmulatorSettings:
    T_base_table: tuple[tuple[float, ...], ...]  # 4x4, the table frame in the UR base frame
    table_size: tuple[float, float]  # full extents, m
    walls: bool  # walls on the table edges (the cell's geometry)
    rod_length: float  # flange to fingertip centre, m
    fingertip_radius: float
    camera_fovy_deg: float
    camera_offset: tuple[float, float, float]
    home_joints: tuple[float, ...]  # where the arm starts, rad
    timestep: float  # physics step, s; a whole fraction of the 2 ms control cycle
    force_limit: float  # N: a robot contact above this is a protective stop
    tcp_offset: tuple[float, ...]  # the controller's TCP setting [x, y, z, rx, ry, rz] (m, rad)
    payload_mass: float  # kg, the controller's payload setting
    payload_cog: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ports: Ports = field(default_factory=Ports)
    controller_version: tuple[int, int, int, int] = (5, 15, 0, 0)
    robot_model: str = "UR5"  # what the dashboard's "get robot model" answers (a UR5e: "UR5")
    serial_number: str = "20235500001"
    unlock_delay_s: float = 5.0
    speed_slider: float = 1.0  # the pendant's speed slider, 0..1
    safety_joint_min: tuple[float, ...] = tuple(float(v) for v in JOINT_LOWER)  # rad
    safety_joint_max: tuple[float, ...] = tuple(float(v) for v in JOINT_UPPER)  # rad
    safety_plane: tuple[float, float, float, float] | None = None  # (nx, ny, nz, d), base frame, m
    scene: dict | None = None  # a SceneSpec as a dict; None: one target box at the table centre
    dh_delta_a: tuple[float, ...] = (0.0,) * 6  # m
    dh_delta_d: tuple[float, ...] = (0.0,) * 6  # m
    dh_delta_alpha: tuple[float, ...] = (0.0,) * 6  # rad
    dh_delta_theta: tuple[float, ...] = (0.0,) * 6  # rad

    def __post_init__(self) -> None:
        T = np.asarray(self.T_base_table, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError("EmulatorSettings.T_base_table must be a finite 4x4 matrix")
        if len(self.home_joints) != 6 or not all(math.isfinite(v) for v in self.home_joints):
            raise ValueError("EmulatorSettings.home_joints must be 6 finite angles (rad)")
        if len(self.tcp_offset) != 6 or not all(math.isfinite(v) for v in self.tcp_offset):
            raise ValueError("EmulatorSettings.tcp_offset must be 6 finite values [x, y, z, rx, ry, rz]")
        for name in ("rod_length", "fingertip_radius", "timestep", "force_limit"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"EmulatorSettings.{name} must be finite and > 0, got {v!r}")
        steps = CONTROL_PERIOD_S / self.timestep
        if abs(steps - round(steps)) > 1e-6 or round(steps) < 1:
            raise ValueError(f"EmulatorSettings.timestep must divide the {CONTROL_PERIOD_S * 1000:.0f} ms control "
                             f"cycle into whole steps, got {self.timestep}")
        for name in ("payload_mass", "unlock_delay_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"EmulatorSettings.{name} must be finite and >= 0, got {v!r}")
        if not isinstance(self.robot_model, str) or not self.robot_model.strip():
            raise ValueError(f"EmulatorSettings.robot_model must name a model (\"UR5\"), got {self.robot_model!r}")
        if not (math.isfinite(self.speed_slider) and 0.0 <= self.speed_slider <= 1.0):
            raise ValueError(f"EmulatorSettings.speed_slider must be in [0, 1], got {self.speed_slider!r}")
        lo, hi = np.asarray(self.safety_joint_min, dtype=float), np.asarray(self.safety_joint_max, dtype=float)
        if lo.shape != (6,) or hi.shape != (6,) or not np.all(np.isfinite(lo)) or not np.all(np.isfinite(hi)) \
                or np.any(lo >= hi):
            raise ValueError("EmulatorSettings.safety_joint_min / safety_joint_max must be 6 finite angles each "
                             "(rad), min below max")
        if self.safety_plane is not None:
            plane = np.asarray(self.safety_plane, dtype=float)
            if plane.shape != (4,) or not np.all(np.isfinite(plane)) or abs(np.linalg.norm(plane[:3]) - 1.0) > 1e-6:
                raise ValueError("EmulatorSettings.safety_plane must be (nx, ny, nz, d) with a unit normal, or None")
        for name in ("dh_delta_a", "dh_delta_d", "dh_delta_alpha", "dh_delta_theta"):
            v = tuple(getattr(self, name))
            if len(v) != 6 or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in v):
                raise ValueError(f"EmulatorSettings.{name} must be 6 finite numbers, got {v!r}")
            object.__setattr__(self, name, tuple(float(x) for x in v))
        if len(set(self.ports)) != len(self.ports) or not all(0 < p < 65536 for p in self.ports):
            raise ValueError(f"EmulatorSettings.ports must be distinct TCP ports, got {tuple(self.ports)}")
        object.__setattr__(self, "ports", Ports(*self.ports))

    @property
    def dh_deltas(self) -> DHDeltas:
        return DHDeltas(self.dh_delta_a, self.dh_delta_d, self.dh_delta_alpha, self.dh_delta_theta)

    @property
    def dh_table(self) -> tuple[DHLink, ...]:
        """The arm's true DH table: the nominal one plus the calibration deltas."""
        return calibrated_table(self.dh_deltas, UR5E_DH)

    @property
    def steps_per_cycle(self) -> int:
        return int(round(CONTROL_PERIOD_S / self.timestep))

    def to_json(self) -> str:
        d = asdict(self)
        d["ports"] = dict(self.ports._asdict())
        return json.dumps(d)

    @classmethod
    def from_json(cls, text: str) -> "EmulatorSettings":
        d = json.loads(text)
        d["ports"] = Ports(**d.get("ports", {}))
        for k in ("T_base_table",):
            d[k] = tuple(tuple(float(x) for x in row) for row in d[k])
        for k in ("table_size", "camera_offset", "home_joints", "tcp_offset", "payload_cog", "controller_version",
                  "safety_joint_min", "safety_joint_max", "dh_delta_a", "dh_delta_d", "dh_delta_alpha",
                  "dh_delta_theta"):
            if k in d:
                d[k] = tuple(d[k])
        if d.get("safety_plane") is not None:
            d["safety_plane"] = tuple(d["safety_plane"])
        return cls(**d)

    @classmethod
    def for_twin(cls, twin_settings, *, force_limit: float, tcp_offset, payload_mass: float, **extra) -> "EmulatorSettings":
        """From a ``hardware.sim.twin.TwinSettings`` in arm mode (the twin the app would build):
        its arm's DH table gives the calibration deltas."""
        from hardware.ur5e.dh import table_deltas

        spec = twin_settings.arm_spec
        if spec is None or twin_settings.home_joints is None:
            raise ValueError("the UR controller emulator needs an arm-mode twin (arm_spec and home_joints)")
        cell = twin_settings.cell
        values = dict(
            T_base_table=tuple(tuple(float(x) for x in row) for row in np.asarray(cell.T_base_table)),
            table_size=(float(cell.size_x), float(cell.size_y)), walls=bool(cell.walls),
            rod_length=float(spec.rod_length), fingertip_radius=float(spec.fingertip_radius),
            camera_fovy_deg=float(spec.camera_fovy_deg), camera_offset=tuple(float(x) for x in spec.camera_offset),
            home_joints=tuple(float(x) for x in twin_settings.home_joints), timestep=float(twin_settings.timestep),
            force_limit=float(force_limit), tcp_offset=tuple(float(x) for x in tcp_offset),
            payload_mass=float(payload_mass),
        )
        deltas = table_deltas(spec.dh, UR5E_DH)
        values.update(dh_delta_a=deltas.a, dh_delta_d=deltas.d, dh_delta_alpha=deltas.alpha, dh_delta_theta=deltas.theta)
        values.update(extra)  # any field may be overridden (ports, unlock delay, a scene ...)
        return cls(**values)
