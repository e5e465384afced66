"""Plain data passed between the hardware layer and the rest of the app.

Units are SI: metres, radians, seconds. Images: colour uint8 HxWx3 RGB, depth float32 HxW
in metres with 0 meaning "no reading".
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels (OpenCV convention, no distortion)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, width: int, height: int) -> "Intrinsics":
        sx, sy = width / self.width, height / self.height
        return Intrinsics(width, height, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy)


@dataclass
class RGBDFrame:
    """One aligned colour + depth capture.

    ``T_base_camera`` is the camera pose in the robot base frame at capture time when the
    source knows it (the twin always does; a real eye-in-hand camera gets it from the robot's
    flange pose and the hand-eye calibration, filled in by the app).
    """

    color: np.ndarray  # HxWx3 uint8 RGB
    depth: np.ndarray  # HxW float32 metres, 0 = no reading
    intrinsics: Intrinsics
    timestamp: float
    T_base_camera: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.color.dtype != np.uint8 or self.color.ndim != 3 or self.color.shape[2] != 3:
            raise ValueError(f"RGBDFrame.color must be HxWx3 uint8, got {self.color.shape} {self.color.dtype}")
        if self.depth.dtype != np.float32 or self.depth.ndim != 2:
            raise ValueError(f"RGBDFrame.depth must be HxW float32, got {self.depth.shape} {self.depth.dtype}")
        if self.depth.shape != self.color.shape[:2]:
            raise ValueError(f"colour {self.color.shape[:2]} and depth {self.depth.shape} sizes differ")


@dataclass
class JointTrajectory:
    """Joint positions (N x 6, radians) at increasing times (N, seconds from start).

    ``segments`` optionally names the part of the motion each point belongs to
    ("approach", "push", "retreat", ...), so the robot can tell a push from a transfer.
    """

    times: np.ndarray
    positions: np.ndarray
    segments: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.times = np.asarray(self.times, dtype=float)
        self.positions = np.asarray(self.positions, dtype=float)
        if self.positions.ndim != 2 or self.positions.shape[0] != self.times.shape[0]:
            raise ValueError("JointTrajectory: positions must be N x dof with one time per row")
        if self.times.shape[0] and (np.any(np.diff(self.times) <= 0) or self.times[0] < 0):
            raise ValueError("JointTrajectory: times must start at >= 0 and strictly increase")
        if self.segments and len(self.segments) != len(self.times):
            raise ValueError("JointTrajectory: one segment label per point")

    @property
    def duration(self) -> float:
        return float(self.times[-1]) if len(self.times) else 0.0

    def sample(self, t: float) -> np.ndarray:
        """Linearly interpolated joint positions at time t (clamped to the ends)."""
        if t <= self.times[0]:
            return self.positions[0].copy()
        if t >= self.times[-1]:
            return self.positions[-1].copy()
        i = int(np.searchsorted(self.times, t)) - 1
        a = (t - self.times[i]) / (self.times[i + 1] - self.times[i])
        return (1 - a) * self.positions[i] + a * self.positions[i + 1]


class RobotMode(str, enum.Enum):
    DISCONNECTED = "disconnected"
    IDLE = "idle"
    RUNNING = "running"
    PROTECTIVE_STOP = "protective_stop"
    EMERGENCY_STOP = "emergency_stop"
    FAULT = "fault"


@dataclass(frozen=True)
class RobotStatus:
    connected: bool
    mode: RobotMode
    protective_stop: bool = False
    emergency_stop: bool = False
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.connected and not self.protective_stop and not self.emergency_stop and self.mode != RobotMode.FAULT
