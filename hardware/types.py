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
    """Pinhole intrinsics in pixels (OpenCV convention), with the lens distortion when the
    source knows it.

    ``distortion``: the coefficients as the camera reports them, for the Brown-Conrady family
    in OpenCV's order (k1, k2, p1, p2, k3); ``distortion_model`` names the model as
    librealsense does ("brown_conrady", "inverse_brown_conrady", "modified_brown_conrady",
    "kannala_brandt4", "ftheta"). Both empty: no distortion (the twin renders a pinhole).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = ()
    distortion_model: str = ""

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, width: int, height: int) -> "Intrinsics":
        # The coefficients act on normalised image coordinates, so a resize keeps them.
        sx, sy = width / self.width, height / self.height
        return Intrinsics(width, height, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy,
                          self.distortion, self.distortion_model)

    def to_dict(self) -> dict:
        """Plain JSON-ready values (for run records and exported scenes)."""
        return {"width": int(self.width), "height": int(self.height), "fx": float(self.fx), "fy": float(self.fy),
                "cx": float(self.cx), "cy": float(self.cy), "distortion": [float(k) for k in self.distortion],
                "distortion_model": self.distortion_model}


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


class Segment(str, enum.Enum):
    """The part of a motion a trajectory point belongs to. Drivers use it to tell a push (the
    finger is meant to touch things) from a transfer (any contact is a fault)."""

    APPROACH = "approach"  # above the table, toward the first contact point
    DESCEND = "descend"  # straight down onto the contact path
    PUSH = "push"  # along the contact path
    LIFT = "lift"  # straight up off it
    RETURN = "return"  # back to the observation pose
    TRANSFER = "transfer"  # any other joint move (home, calibration poses)


# Each label's value, by value or member (a str enum hashes as its value): checking a few
# hundred labels per trajectory with a dict, not the Enum constructor.
_SEGMENT_VALUES: dict[str, str] = {s.value: s.value for s in Segment}

# Points where the fingertip is meant to be at or near the table and the objects.
CONTACT_SEGMENTS: frozenset[Segment] = frozenset({Segment.DESCEND, Segment.PUSH, Segment.LIFT})
# Every arm driver judges the TCP (push) force over this long, a running mean: the controller's
# wrist-force estimate is noisy, and a 2 ms spike of a stiff contact is not a push that jammed.
FORCE_WINDOW_S = 0.02


@dataclass(frozen=True)
class GuardStop:
    """A push an arm driver ended early, without a fault: the pushing force (the FORCE_WINDOW_S
    mean) passed the driver's push guard in a push segment. The arm stopped there and holds;
    the rest of the trajectory (lift, return) was not run, so the caller must move it off."""

    time_s: float  # into the trajectory
    force_n: float  # the mean that passed the guard
    guard_n: float  # the guard
    what: str = ""  # the contact, where the driver can tell (the twin: "fingertip and obstacle_3")
    joints: tuple[float, ...] | None = None  # the measured joints at the cycle the guard tripped (rad)

    def describe(self) -> str:
        on = f" between {self.what}" if self.what else ""
        return (f"push guard: {self.force_n:.1f} N ({FORCE_WINDOW_S * 1e3:.0f} ms mean){on} at t = {self.time_s:.2f} s "
                f"(guard {self.guard_n:.0f} N): the push ended there")


@dataclass(frozen=True)
class DeviceIdentity:
    """Which device a driver talks to, read from the device at connect: one set of keys for
    every device of the cell (the robot's controller, the camera), so a record says which arm
    and which camera made it. ``firmware``: the device's own software version (PolyScope for
    a UR controller). A twin reports its own (model "UR5e twin")."""

    device: str  # "robot", "camera"
    model: str
    serial: str
    firmware: str
    # what the device runs with, as read back from it (a camera: its preset, exposure, gain,
    # white balance, laser power, depth units); empty where a driver has nothing to say
    settings: dict = field(default_factory=dict, compare=False)

    def to_dict(self) -> dict:
        out = {"device": self.device, "model": self.model, "serial": self.serial, "firmware": self.firmware}
        if self.settings:
            out["settings"] = dict(self.settings)
        return out


@dataclass(frozen=True, kw_only=True)
class JointLimits:
    """What a joint trajectory may ask of the arm; radians, seconds.

    ``lower`` / ``upper``: position range per joint. ``max_speed`` / ``max_acc``: the same bound
    on every joint. ``max_step``: the most any joint may move between two consecutive points
    (more is a jump: an IK branch switch, or a point missing).
    """

    lower: tuple[float, ...]
    upper: tuple[float, ...]
    max_speed: float
    max_acc: float
    max_step: float

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.lower, float), np.asarray(self.upper, float)
        if lo.shape != hi.shape or lo.ndim != 1 or not len(lo):
            raise ValueError("JointLimits: lower and upper need one value per joint")
        values = np.concatenate([lo, hi, [self.max_speed, self.max_acc, self.max_step]])
        if not np.all(np.isfinite(values)):
            raise ValueError("JointLimits: every limit must be finite")
        if np.any(hi <= lo):
            raise ValueError("JointLimits: upper must be above lower on every joint")
        if min(self.max_speed, self.max_acc, self.max_step) <= 0:
            raise ValueError("JointLimits: max_speed, max_acc and max_step must be > 0")
        object.__setattr__(self, "lower", tuple(float(x) for x in lo))
        object.__setattr__(self, "upper", tuple(float(x) for x in hi))

    @property
    def dof(self) -> int:
        return len(self.lower)


@dataclass
class JointTrajectory:
    """Joint positions (N x 6, radians) at increasing times (N, seconds from start).

    ``segments`` optionally names the part of the motion each point belongs to (a
    ``Segment`` value: "approach", "push", ...), so the robot can tell a push from a transfer.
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
        try:
            self.segments = [_SEGMENT_VALUES[s] for s in self.segments]
        except (KeyError, TypeError):
            bad = next(s for s in self.segments if s not in Segment._value2member_map_)
            raise ValueError(f"JointTrajectory: unknown segment {bad!r}; "
                             f"choose from {', '.join(s.value for s in Segment)}") from None

    @property
    def duration(self) -> float:
        return float(self.times[-1]) if len(self.times) else 0.0

    def in_contact(self) -> np.ndarray:
        """(N,) bool: the points of the contact segments (descend, push, lift)."""
        contact = {s.value for s in CONTACT_SEGMENTS}
        return np.array([s in contact for s in self.segments], dtype=bool) if self.segments else \
            np.zeros(len(self.times), dtype=bool)

    def in_push(self) -> np.ndarray:
        """(N,) bool: the points of the push segments (along the contact paths)."""
        return np.array([s == Segment.PUSH.value for s in self.segments], dtype=bool) if self.segments else \
            np.zeros(len(self.times), dtype=bool)

    def sample(self, t: float) -> np.ndarray:
        """Linearly interpolated joint positions at time t (clamped to the ends)."""
        return self.sample_many(np.array([float(t)]))[0]

    def sample_many(self, ts: np.ndarray) -> np.ndarray:
        """Linearly interpolated joint positions at each of ``ts`` (len(ts) x joints), clamped to
        the ends (the start winning on a one-point trajectory)."""
        ts = np.asarray(ts, dtype=float)
        times, pos = self.times, self.positions
        i = np.clip(np.searchsorted(times, ts) - 1, 0, max(len(times) - 2, 0))
        if len(times) > 1:
            a = ((ts - times[i]) / (times[i + 1] - times[i]))[:, None]
            out = (1 - a) * pos[i] + a * pos[i + 1]
        else:  # one point: every t is at or past an end, set below
            out = np.empty((len(ts), pos.shape[1]))
        out[ts >= times[-1]] = pos[-1]
        out[ts <= times[0]] = pos[0]
        return out

    def segment_at(self, t: float) -> str:
        """The segment label of the point the motion is heading to at time t ("" if none)."""
        if not self.segments:
            return ""
        i = min(int(np.searchsorted(self.times, t)), len(self.segments) - 1)
        return self.segments[i]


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
