"""The app's configuration: a pydantic schema that mirrors ``config.toml`` key for key.

One model per ``[section]``; every key is required (``config.toml`` at the repository root is
the one place default values live), unknown keys are refused, TOML types are taken strictly
(``width = "1280"`` or ``crop_px = 256.0`` is an error, ``x = 0`` for a float is fine).

Angles are in degrees in the file and in the fields (``*_deg``); the properties without the
suffix return radians, and arrays come back as numpy. Models are frozen: to change a value,
use :func:`apply_overrides`, which validates the result.

Any problem becomes :class:`tso_app.errors.BadInput` with a one-line message naming the file
and the key (see :func:`load_config`).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationInfo,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from hardware.factory import CAMERAS, ROBOTS
from hardware.types import Intrinsics



# The drivers' names: hardware.factory's registry is the one list (tso_app.cell.drivers checks
# at import that each has its settings function).
RobotDriver = Literal[tuple(ROBOTS)]  # type: ignore[valid-type]
CameraDriver = Literal[tuple(CAMERAS)]  # type: ignore[valid-type]


# --------------------------------------------------------------------------- value types


def _exact_length(n: int):
    def check(v: tuple) -> tuple:
        if len(v) != n:
            raise PydanticCustomError(
                "tso_length", "must have exactly {n} values (got {got})", {"n": n, "got": len(v)}
            )
        return v

    return AfterValidator(check)


def _vector(n: int, item: Any = float):
    """A TOML array of exactly n items (held as a tuple, since the models are frozen)."""
    return Annotated[tuple[item, ...], _exact_length(n)]


Hue = Annotated[int, Field(ge=0, le=179)]  # OpenCV HSV: H is 0-179
Sat = Annotated[int, Field(ge=0, le=255)]
Val = Annotated[int, Field(ge=0, le=255)]
HSV = Annotated[tuple[Hue, Sat, Val], _exact_length(3)]
JointDeg = Annotated[float, Field(ge=-360.0, le=360.0)]  # UR5e joint range


UR5E_REACH = 0.85  # m, from the base axis (REFERENCE: reach 850 mm)
# The heightmap covers the table plus this margin on every side (policies.features.FeatureSpec
# grid_margin), at [features] pixel_size: keep it to at most this many cells per side.
_GRID_MARGIN = 0.02
MAX_GRID_SIDE = 2048


def _custom(msg: str, **ctx: Any) -> PydanticCustomError:
    return PydanticCustomError("tso_value", msg, ctx)


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def toml_value(v: Any) -> str:
    """A value as TOML text (the run record's config, the error messages)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):  # an inline table; a key set to None is left out (TOML has no null)
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items() if x is not None) + "}"
    return repr(v)


class _Section(BaseModel):
    # Every float finite: a NaN or an infinity would switch off the comparison it enters.
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _arrays_as_tuples(cls, data: Any) -> Any:
        # TOML arrays load as lists; the frozen models hold tuples, and strict mode wants
        # the exact type, so convert here rather than loosen every field.
        if isinstance(data, dict):
            return {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        return data


# --------------------------------------------------------------------------- sections


class RobotConfig(_Section):
    driver: RobotDriver
    host: str
    connect_timeout_s: float = Field(ge=0.1, le=120)
    rtde_frequency_hz: float = Field(ge=10, le=500)  # UR e-Series RTDE runs at up to 500 Hz
    home_joints_deg: _vector(6, JointDeg)
    # What every trajectory may ask of each joint (IK, the gate, the drivers): the cable on the
    # wrist allows less than the UR5e's +-360 deg. The pendant's joint limits should be the same.
    joint_min_deg: _vector(6, JointDeg)
    joint_max_deg: _vector(6, JointDeg)
    tool_rod_length: float = Field(ge=0.02, le=0.5)  # the planning model's range
    fingertip_radius: float = Field(gt=0.004, le=0.03)  # thicker than the 4 mm rod
    start_tolerance_deg: float = Field(gt=0, le=5.0)
    payload_kg: float = Field(ge=0, le=5.0)  # UR5e payload 5 kg
    payload_tolerance_kg: float = Field(ge=0, le=5.0)
    tcp_tolerance_mm: float = Field(ge=0, le=50)
    tcp_rotation_tolerance_deg: float = Field(ge=0, le=10)
    payload_cog_m: _vector(3, Annotated[float, Field(ge=-0.5, le=0.5)])  # flange frame
    payload_cog_tolerance_mm: float = Field(ge=0, le=100)
    watchdog_hz: float = Field(ge=10, le=500)  # the RTDE watchdog: at least 10 Hz, at most the RTDE rate
    kinematics_tolerance_mm: float = Field(gt=0, le=5.0)  # fitted model vs the controller's forward kinematics
    kinematics_dir: str  # where kinematics fits are stored; "": the user's data folder

    @property
    def kinematics_folder(self) -> Path:
        """``kinematics_dir`` as given (relative to the config, resolved by AppConfig), or the
        user's data folder: $XDG_DATA_HOME/tso-app/kinematics, else ~/.local/share/tso-app/kinematics."""
        if self.kinematics_dir.strip():
            return Path(self.kinematics_dir.strip())
        base = os.environ.get("XDG_DATA_HOME", "").strip() or str(Path("~/.local/share").expanduser())
        return Path(base) / "tso-app" / "kinematics"

    @field_validator("joint_min_deg", "joint_max_deg")
    @classmethod
    def _joint_range(cls, v: tuple, info: ValidationInfo) -> tuple:
        from hardware.ur5e.dh import JOINT_NAMES

        home, lo = info.data.get("home_joints_deg"), info.data.get("joint_min_deg")
        upper = info.field_name == "joint_max_deg"
        for j, b in enumerate(v):
            if upper and lo is not None and not lo[j] < b:
                raise _custom(f"{JOINT_NAMES[j]} must be above joint_min_deg = {lo[j]:g}, got {b:g}")
            if home is not None and (home[j] > b if upper else home[j] < b):
                raise _custom(f"{JOINT_NAMES[j]} {b:g} leaves the home pose outside (home_joints_deg {home[j]:g})")
        return v

    @property
    def joint_range(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper), (6,) radians each."""
        return np.deg2rad(np.asarray(self.joint_min_deg, float)), np.deg2rad(np.asarray(self.joint_max_deg, float))

    @property
    def start_tolerance(self) -> float:
        """rad"""
        return math.radians(self.start_tolerance_deg)

    @field_validator("host")
    @classmethod
    def _host_needed(cls, v: str, info: ValidationInfo) -> str:
        if info.data.get("driver") == "ur5e" and not v.strip():
            raise _custom('must name the UR5e controller when driver = "ur5e"')
        return v

    @property
    def home_joints(self) -> np.ndarray:
        """Home / observation pose, (6,) radians."""
        return np.deg2rad(np.asarray(self.home_joints_deg, dtype=float))


class CameraConfig(_Section):
    driver: CameraDriver
    mount: Literal["wrist", "fixed"]
    serial: str
    width: int = Field(ge=64, le=4096)
    height: int = Field(ge=48, le=4096)
    fps: Literal[6, 15, 30, 60, 90]  # the D415's frame rates
    depth_width: int = Field(ge=64, le=4096)
    depth_height: int = Field(ge=48, le=4096)
    # "device": a real camera's (and a recording's) own intrinsics are used, and a calibration
    # file is checked against the camera connected; "config": they must agree with fx..cy.
    intrinsics: Literal["device", "config"]
    fx: float = Field(gt=0, le=100_000)
    fy: float = Field(gt=0, le=100_000)
    cx: float = Field(ge=0)
    cy: float = Field(ge=0)
    depth_min: float = Field(ge=0, le=5)
    depth_max: float = Field(gt=0, le=10)
    timeout_s: float = Field(ge=0.05, le=60)
    warmup_frames: int = Field(ge=0, le=300)
    depth_frames: int = Field(ge=1, le=15)
    filters: tuple[Literal["spatial", "temporal", "hole_filling"], ...]
    intrinsics_tolerance_px: float = Field(gt=0, le=100)
    preset: str  # a built-in D400 visual preset by name, or a .json preset file
    laser_power: float = Field(ge=0, le=360)  # mW, a D415's range
    color_exposure: float = Field(ge=0, le=10000)  # 0: locked at auto-exposure's value after the warm-up
    color_gain: float = Field(ge=0, le=128)
    white_balance: float = Field(ge=0, le=6500)  # K

    @field_validator("preset")
    @classmethod
    def _preset(cls, v: str) -> str:
        from hardware.realsense.pinning import preset_kind

        try:
            preset_kind(v)
        except ValueError as e:
            raise _custom(str(e)) from None
        return v

    @field_validator("filters")
    @classmethod
    def _filters_once(cls, v: tuple) -> tuple:
        if len(set(v)) != len(v):
            raise _custom("names a filter twice")
        return v

    @field_validator("fx", "fy")
    @classmethod
    def _field_of_view(cls, v: float, info: ValidationInfo) -> float:
        # A pinhole camera sees between 10 and 150 deg across the image: anything else is a
        # typo (and breaks the twin's renderer).
        side = info.data.get("width" if info.field_name == "fx" else "height")
        if side is not None:
            fov = math.degrees(2 * math.atan(0.5 * side / v))
            if not 10.0 <= fov <= 150.0:
                lo, hi = 0.5 * side / math.tan(math.radians(75)), 0.5 * side / math.tan(math.radians(5))
                raise _custom(f"gives a {fov:.1f} deg field of view; must be {lo:.0f}..{hi:.0f} px (10..150 deg)")
        return v

    @field_validator("cx")
    @classmethod
    def _cx_in_image(cls, v: float, info: ValidationInfo) -> float:
        w = info.data.get("width")
        if w is not None and v > w:
            raise _custom("must be inside the image (<= width = {w})", w=w)
        return v

    @field_validator("cy")
    @classmethod
    def _cy_in_image(cls, v: float, info: ValidationInfo) -> float:
        h = info.data.get("height")
        if h is not None and v > h:
            raise _custom("must be inside the image (<= height = {h})", h=h)
        return v

    @field_validator("depth_max")
    @classmethod
    def _depth_range(cls, v: float, info: ValidationInfo) -> float:
        lo = info.data.get("depth_min")
        if lo is not None and v <= lo:
            raise _custom("must be > depth_min = {lo}", lo=lo)
        return v

    @property
    def config_intrinsics(self) -> Intrinsics:
        """fx, fy, cx, cy at width x height: the twin's camera, and what a D415 must agree with
        under intrinsics = "config"."""
        return Intrinsics(self.width, self.height, self.fx, self.fy, self.cx, self.cy)


class TableConfig(_Section):
    size_x: float = Field(ge=0.1, le=1.5)
    size_y: float = Field(ge=0.1, le=1.5)
    x: float = Field(ge=-UR5E_REACH, le=UR5E_REACH)
    y: float = Field(ge=-UR5E_REACH, le=UR5E_REACH)
    z: float = Field(ge=-0.5, le=0.5)
    yaw_deg: float = Field(ge=-360, le=360)
    walls: bool

    @model_validator(mode="after")
    def _within_reach(self) -> "TableConfig":
        # Every corner of the table within the arm's reach of its base axis.
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        far = max(math.hypot(self.x + c * dx - s * dy, self.y + s * dx + c * dy)
                  for dx in (-self.size_x / 2, self.size_x / 2) for dy in (-self.size_y / 2, self.size_y / 2))
        if far > UR5E_REACH:
            raise _custom(f"[table] x, y, size: a table corner is {far:.2f} m from the robot base; the UR5e reaches "
                          f"{UR5E_REACH} m")
        return self

    @property
    def yaw(self) -> float:
        """Yaw of the table frame about the base z axis, radians."""
        return math.radians(self.yaw_deg)

    @property
    def T_base_table(self) -> np.ndarray:
        """4x4 pose of the table frame in the base frame (translation x, y, z; yaw about z)."""
        T = np.eye(4)
        T[:3, :3] = _rz(self.yaw)
        T[:3, 3] = (self.x, self.y, self.z)
        return T


# ArUco dictionaries of OpenCV (cv2.aruco.DICT_*), named here so the schema needs no cv2.
ArucoDictionary = Literal[
    "DICT_4X4_50", "DICT_4X4_100", "DICT_4X4_250", "DICT_4X4_1000", "DICT_5X5_50", "DICT_5X5_100",
    "DICT_5X5_250", "DICT_5X5_1000", "DICT_6X6_50", "DICT_6X6_100", "DICT_6X6_250", "DICT_6X6_1000",
    "DICT_7X7_50", "DICT_7X7_100", "DICT_7X7_250", "DICT_7X7_1000", "DICT_ARUCO_ORIGINAL",
    "DICT_APRILTAG_16h5", "DICT_APRILTAG_25h9", "DICT_APRILTAG_36h10", "DICT_APRILTAG_36h11",
]


class CalibrationConfig(_Section):
    file: str
    # --- the ChArUco board (tso-app calibrate) ---
    board_squares: _vector(2, Annotated[int, Field(ge=2, le=40)])
    board_square_m: float = Field(gt=0, le=0.5)
    board_marker_m: float = Field(gt=0, le=0.5)
    board_dictionary: ArucoDictionary
    board_legacy_pattern: bool
    board_center_m: _vector(2, Annotated[float, Field(ge=-2.0, le=2.0)])
    board_yaw_deg: float = Field(ge=-360, le=360)
    board_thickness_m: float = Field(ge=0, le=0.05)
    poses: int = Field(ge=3, le=100)
    # --- the pass mark: a calibration past any of these is refused ---
    max_residual_px: float = Field(gt=0, le=10.0)
    max_residual_mm: float = Field(gt=0, le=20.0)
    max_residual_deg: float = Field(gt=0, le=5.0)
    max_table_correction_mm: float = Field(gt=0, le=50.0)
    check_max_corner_px: float = Field(gt=0, le=50.0)  # check step 3: corners predicted vs detected
    # --- the table touched with the tool (tso-app calibrate --touch) ---
    touch_points: int = Field(ge=3, le=12)
    touch_radius_m: float = Field(ge=0.02, le=0.5)
    touch_speed_mm_s: float = Field(gt=0, le=10.0)  # the UR5e driver's touch refuses faster
    touch_force_n: float = Field(ge=1.0, le=30.0)  # below the push force limit, above the sensor's noise
    touch_search_mm: float = Field(ge=1.0, le=30.0)
    touch_tolerance_mm: float = Field(gt=0, le=10.0)

    def pass_mark(self):
        """The pass mark as ``calibration.file.PassMark``."""
        from calibration.file import PassMark

        return PassMark(self.max_residual_px, self.max_residual_mm, self.max_residual_deg,
                        self.max_table_correction_mm)

    @property
    def path(self) -> Path | None:
        """The calibration file, or None for the twin's ground truth."""
        return Path(self.file) if self.file.strip() else None

    @field_validator("board_marker_m")
    @classmethod
    def _marker_in_square(cls, v: float, info: ValidationInfo) -> float:
        sq = info.data.get("board_square_m")
        if sq is not None and v >= sq:
            raise _custom("must be < board_square_m = {sq} (the marker sits inside a square)", sq=sq)
        return v

    @property
    def board_yaw(self) -> float:
        """rad"""
        return math.radians(self.board_yaw_deg)


class FeaturesConfig(_Section):
    pixel_size: float = Field(ge=0.0005, le=0.01)
    crop_px: int = Field(ge=16, le=1024)
    pooled_px: int = Field(ge=8, le=512)
    obstacle_min_height: float = Field(ge=0, le=0.05)
    finger_margin: float = Field(ge=0, le=0.05)
    target_hsv_low: HSV
    target_hsv_high: HSV
    target_hsv_low2: HSV
    target_hsv_high2: HSV
    min_target_pixels: int = Field(ge=1, le=100_000)

    @field_validator("min_target_pixels")
    @classmethod
    def _target_fits(cls, v: int, info: ValidationInfo) -> int:
        crop = info.data.get("crop_px")
        if crop is not None and v > crop * crop // 4:
            raise _custom("must be <= {m}: a target that large does not fit the crop_px = {c} view", m=crop * crop // 4,
                          c=crop)
        return v

    @field_validator("pooled_px")
    @classmethod
    def _pooling_divides(cls, v: int, info: ValidationInfo) -> int:
        crop = info.data.get("crop_px")
        if crop is not None and crop % v != 0:
            raise _custom("must divide crop_px = {crop} (V is crop_px pooled down)", crop=crop)
        return v

    @field_validator("target_hsv_high", "target_hsv_high2")
    @classmethod
    def _high_above_low(cls, v: tuple, info: ValidationInfo) -> tuple:
        low_key = "target_hsv_low" + info.field_name.removeprefix("target_hsv_high")
        low = info.data.get(low_key)
        if low is not None and any(h < lo for h, lo in zip(v, low)):
            raise _custom("must be >= {k} = {low} in every channel", k=low_key, low=list(low))
        return v

    @property
    def target_hsv_ranges(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The two (low, high) uint8 HSV ranges for cv2.inRange; red wraps around H = 0."""
        pairs = [(self.target_hsv_low, self.target_hsv_high), (self.target_hsv_low2, self.target_hsv_high2)]
        return [(np.array(lo, np.uint8), np.array(hi, np.uint8)) for lo, hi in pairs]


class AgentOptionsConfig(_Section):
    """A learned agent's options over its bundle's own (manifest "agent_options"; policies.bundle
    AGENT_OPTIONS): a key left out keeps the bundle's value."""

    mask_unchanged_push_obstacle: bool | None = None
    fall_guard_margin: float | None = Field(default=None, ge=0.0, le=0.1)  # m
    fallback_when_unusable: bool | None = None
    roll_guard_per_radius: float | None = Field(default=None, ge=0.0, le=100.0)
    push_target_q_bonus: float | None = Field(default=None, ge=0.0, le=1.0)  # Q units
    fall_guard_chain: bool | None = None
    turn_after_blocked_push: bool | None = None

    def overrides(self) -> dict:
        """The options set here (name -> value)."""
        return {k: v for k, v in self.model_dump().items() if v is not None}


class PolicyConfig(_Section):
    dir: str
    baseline: Literal["", "random", "heuristic"]
    agent_options: AgentOptionsConfig = AgentOptionsConfig()

    @property
    def path(self) -> Path | None:
        """The policy bundle folder, or None when it is left empty."""
        return Path(self.dir) if self.dir.strip() else None


class EpisodeConfig(_Section):
    env: Literal["env1", "env2", "env3"]
    max_steps: int = Field(ge=1, le=1000)
    d_sing: float = Field(gt=0, le=0.2)
    push_target_distance: _vector(2, Annotated[float, Field(gt=0, le=0.3)])
    push_obstacle_distance: float = Field(gt=0, le=0.3)
    slide_distance: float = Field(gt=0, le=0.3)
    slide_push_distance: float = Field(gt=0, le=0.3)
    wall_near_distance: float = Field(ge=0, le=0.2)

    @field_validator("push_target_distance")
    @classmethod
    def _min_max(cls, v: tuple) -> tuple:
        if v[0] > v[1]:
            raise _custom("must be [min, max] with min <= max")
        return v


class SafetyConfig(_Section):
    # The box the tool stays in (table frame): at most a metre from the table centre, and never
    # more than a centimetre below the table surface.
    workspace_min: Annotated[tuple[Annotated[float, Field(ge=-1.0, le=1.0)], ...], _exact_length(3)]
    workspace_max: Annotated[tuple[Annotated[float, Field(ge=-1.0, le=1.0)], ...], _exact_length(3)]
    table_clearance: float = Field(ge=0, le=0.2)
    max_joint_speed_deg_s: float = Field(gt=0, le=180)  # UR5e joint speed limit
    max_joint_acc_deg_s2: float = Field(gt=0, le=800)  # the UR5e's largest joint acceleration setting
    contact_force_limit: float = Field(gt=0, le=150)  # N
    push_force_limit: float = Field(gt=0, le=150)  # N, the real arm's TCP limit in the contact segments
    # N: a push (the push segment) that meets this much TCP force ends there, without a fault,
    # and the arm lifts off; below push_force_limit, which stays the protective stop.
    push_guard_force: float = Field(gt=0, le=150)
    max_joint_step_deg: float = Field(gt=0, le=45)

    @field_validator("workspace_min")
    @classmethod
    def _not_below_table(cls, v: tuple) -> tuple:
        if v[2] < -0.01:
            raise _custom("z must be >= -0.01: the tool never goes more than 1 cm below the table surface")
        return v

    @field_validator("push_guard_force")
    @classmethod
    def _guard_below_the_limit(cls, v: float, info: ValidationInfo) -> float:
        limit = info.data.get("push_force_limit")
        if limit is not None and v >= limit:
            raise _custom("must be < push_force_limit = {limit}: the guard ends a push before the protective stop",
                          limit=limit)
        return v

    @field_validator("workspace_max")
    @classmethod
    def _box_not_empty(cls, v: tuple, info: ValidationInfo) -> tuple:
        lo = info.data.get("workspace_min")
        if lo is not None and any(hi <= l for hi, l in zip(v, lo)):
            raise _custom("must be > workspace_min = {lo} on every axis", lo=list(lo))
        return v

    @property
    def workspace_box(self) -> tuple[np.ndarray, np.ndarray]:
        """(min, max) corners of the workspace box in the table frame, metres."""
        return np.asarray(self.workspace_min, float), np.asarray(self.workspace_max, float)

    @property
    def max_joint_speed(self) -> float:
        """rad/s"""
        return math.radians(self.max_joint_speed_deg_s)

    @property
    def max_joint_acc(self) -> float:
        """rad/s^2"""
        return math.radians(self.max_joint_acc_deg_s2)

    @property
    def max_joint_step(self) -> float:
        """rad, between consecutive IK waypoints"""
        return math.radians(self.max_joint_step_deg)


class MotionConfig(_Section):
    push_speed: float = Field(ge=0.005, le=0.5)
    transfer_speed: float = Field(ge=0.01, le=1.0)
    approach_height: float = Field(ge=0.01, le=0.3)
    waypoint_spacing: float = Field(ge=0.001, le=0.05)
    ik_position_tolerance: float = Field(ge=1e-5, le=0.005)
    ik_orientation_tolerance_deg: float = Field(ge=0.01, le=10)
    tool_yaw_deg: float = Field(ge=-360, le=360)

    @property
    def ik_orientation_tolerance(self) -> float:
        """rad"""
        return math.radians(self.ik_orientation_tolerance_deg)

    @property
    def tool_yaw(self) -> float:
        """rad, about the table's vertical"""
        return math.radians(self.tool_yaw_deg)


class SimConfig(_Section):
    timestep: float = Field(ge=0.0002, le=0.005)  # the twin's contacts are tuned in this range
    fingertip_timestep: float = Field(ge=0.0002, le=0.005)  # the same range
    scene_timestep: float = Field(ge=0.0002, le=0.005)  # the same range
    mode: Literal["arm", "fingertip"]
    fingertip_camera: Literal["boxes", "raycast", "render"]
    settle_time: float = Field(ge=0, le=5)
    hug_probability: float = Field(ge=0, le=1)
    gl_backend: Literal["auto", "egl", "osmesa", "glfw"]
    overhead_camera: bool
    # --- the twin's true camera mount and table vs the nominal ones (calibration checks) ---
    mount_offset_xyz_m: _vector(3, Annotated[float, Field(ge=-0.05, le=0.05)])
    mount_offset_rpy_deg: _vector(3, Annotated[float, Field(ge=-10.0, le=10.0)])
    table_offset_xyz_m: _vector(3, Annotated[float, Field(ge=-0.05, le=0.05)])
    table_yaw_deg: float = Field(ge=-5.0, le=5.0)
    # --- the UR controller emulator's pendant (run / check --fake --rtde) ---
    emulator_speed_slider: float = Field(ge=0.0, le=1.0)
    emulator_joint_min_deg: _vector(6, JointDeg)
    emulator_joint_max_deg: _vector(6, JointDeg)
    emulator_safety_plane_z_m: float = Field(ge=-0.5, le=0.5)  # table frame: the TCP stays above
    # --- the emulated arm's factory calibration (UR's four DH terms per joint) ---
    dh_delta_a_m: _vector(6, Annotated[float, Field(ge=-0.02, le=0.02)])
    dh_delta_d_m: _vector(6, Annotated[float, Field(ge=-0.02, le=0.02)])
    dh_delta_alpha_deg: _vector(6, Annotated[float, Field(ge=-3.0, le=3.0)])
    dh_delta_theta_deg: _vector(6, Annotated[float, Field(ge=-3.0, le=3.0)])

    @property
    def dh_deltas(self):
        """[sim] dh_delta_* as ``hardware.ur5e.dh.DHDeltas`` (m, rad)."""
        from hardware.ur5e.dh import DHDeltas

        return DHDeltas(tuple(self.dh_delta_a_m), tuple(self.dh_delta_d_m),
                        tuple(math.radians(v) for v in self.dh_delta_alpha_deg),
                        tuple(math.radians(v) for v in self.dh_delta_theta_deg))

    @field_validator("emulator_joint_max_deg")
    @classmethod
    def _emulator_joint_range(cls, v, info: ValidationInfo):
        low = info.data.get("emulator_joint_min_deg")
        if low is not None and any(h <= lo for h, lo in zip(v, low)):
            raise _custom("must be above emulator_joint_min_deg, joint by joint")
        return v


# [randomize_*] key -> (hardware.sim.randomize.RandomizationRanges field, factor from the key's
# unit to the field's): every key but shapes is a [low, high] range.
RANDOMIZE_KEYS: dict[str, tuple[str, float]] = {
    "friction": ("friction", 1.0),
    "mass_kg": ("mass", 1.0),
    "finger_timeconst_s": ("finger_timeconst", 1.0),
    "finger_dampratio": ("finger_dampratio", 1.0),
    "finger_impedance": ("finger_impedance", 1.0),
    "push_speed_scale": ("push_speed_scale", 1.0),
    "push_offset_m": ("push_offset", 1.0),
    "size_scale": ("size_scale", 1.0),
    "depth_noise_scale": ("depth_noise_scale", 1.0),
    "light_scale": ("light_scale", 1.0),
    "color_gain": ("color_gain", 1.0),
    "color_noise": ("color_noise", 1.0),
    "target_hue_offset": ("target_hue_offset", 1.0),
    "camera_offset_m": ("camera_offset", 1.0),
    "camera_rotation_deg": ("camera_rotation", math.pi / 180.0),
    "focal_error": ("focal_error", 1.0),
    "principal_point_px": ("principal_point_error", 1.0),
}
ShapeFamily = Literal["box", "cylinder", "capsule", "ellipsoid", "convex", "L", "T"]
_Range = _vector(2, float)


class RandomizeConfig(_Section):
    """A randomisation profile of the twin ([randomize_train], [randomize_eval]): the ranges
    each episode draws from (hardware.sim.randomize says what each factor does)."""

    friction: _Range
    mass_kg: _Range
    finger_timeconst_s: _Range
    finger_dampratio: _Range
    finger_impedance: _Range
    push_speed_scale: _Range
    push_offset_m: _Range
    shapes: tuple[ShapeFamily, ...]
    size_scale: _Range
    depth_noise_scale: _Range
    light_scale: _Range
    color_gain: _Range
    color_noise: _Range
    target_hue_offset: _Range
    camera_offset_m: _Range
    camera_rotation_deg: _Range
    focal_error: _Range
    principal_point_px: _Range

    @field_validator(*RANDOMIZE_KEYS)
    @classmethod
    def _ordered_and_bounded(cls, v: tuple, info: ValidationInfo) -> tuple:
        from hardware.sim.randomize import LIMITS

        field, unit = RANDOMIZE_KEYS[info.field_name]
        least, most = (x / unit for x in LIMITS[field])
        if v[0] > v[1]:
            raise _custom("must be [low, high] with low <= high")
        if v[0] < least - 1e-12 or v[1] > most + 1e-12:
            raise _custom(f"must lie within [{least:g}, {most:g}]")
        return v

    @field_validator("shapes")
    @classmethod
    def _shapes(cls, v: tuple) -> tuple:
        if not v:
            raise _custom("must name at least one shape family")
        if len(set(v)) != len(v):
            raise _custom("names a shape family twice")
        return v


class RunConfig(_Section):
    data_dir: str
    save_images: bool
    save_animation: bool

    @field_validator("data_dir")
    @classmethod
    def _not_empty(cls, v: str) -> str:
        if not v.strip():
            raise _custom("must name a folder for the run records")
        return v

    @property
    def path(self) -> Path:
        return Path(self.data_dir)


class AppConfig(BaseModel):
    """The whole file. ``source`` is the file it was loaded from (None if built in code)."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    robot: RobotConfig
    camera: CameraConfig
    table: TableConfig
    calibration: CalibrationConfig
    features: FeaturesConfig
    policy: PolicyConfig
    episode: EpisodeConfig
    safety: SafetyConfig
    motion: MotionConfig
    sim: SimConfig
    randomize_train: RandomizeConfig
    randomize_eval: RandomizeConfig
    run: RunConfig

    _source: Path | None = PrivateAttr(default=None)
    _overridden: frozenset[str] = PrivateAttr(default=frozenset())  # "section.key" set by --set

    @model_validator(mode="after")
    def _across_sections(self) -> "AppConfig":
        # The move to the push start runs at approach_height and must pass the safety gate.
        if self.motion.approach_height < self.safety.table_clearance:
            raise _custom(
                "[motion] approach_height = {a}: must be >= [safety] table_clearance = {c}",
                a=self.motion.approach_height,
                c=self.safety.table_clearance,
            )
        # The heightmap (and so every feature's memory and time) stays small.
        side = max(self.table.size_x, self.table.size_y) + 2 * _GRID_MARGIN
        cells = math.ceil(side / self.features.pixel_size)
        if cells > MAX_GRID_SIDE:
            raise _custom(
                f"[features] pixel_size = {self.features.pixel_size}: the heightmap would be {cells} cells across "
                f"the {side - 2 * _GRID_MARGIN:g} m table; at most {MAX_GRID_SIDE} (pixel_size >= "
                f"{side / MAX_GRID_SIDE:.5f})")
        if self.features.crop_px > cells:
            raise _custom("[features] crop_px = {c}: larger than the heightmap ({n} cells across)",
                          c=self.features.crop_px, n=cells)
        return self

    @property
    def source(self) -> Path | None:
        return self._source

    def origin(self, section: str, key: str) -> str:
        """Where ``[section] key`` came from, for an error line: ``--set section.key`` when the
        command line overrode it, else the config file."""
        if f"{section}.{key}" in self._overridden:
            return f"--set {section}.{key}"
        return str(self._source or "config.toml")

    def resolve_path(self, path: Path) -> Path:
        """A path named in the config, relative to the config file's folder (the packaged
        default's folder is the installation root, where policies/exported/ lives), so a
        command works from any working directory. Absolute paths are kept."""
        path = Path(path).expanduser()
        if path.is_absolute() or self._source is None:
            return path
        src = Path(self._source)
        if src.name == "default_config.toml" and src.parent.name == "tso_app":
            base = src.parent.resolve().parent
        else:
            base = src.resolve().parent
        return base / path

    def to_toml(self) -> str:
        """The config as TOML text (no comments), e.g. for the run record; loads back equal."""
        lines = [f"# tso-app config{'' if self.source is None else f' (from {self.source})'}"]
        for section in type(self).model_fields:
            lines.append(f"\n[{section}]")
            for key, value in getattr(self, section).model_dump().items():
                lines.append(f"{key} = {toml_value(value)}")
        return "\n".join(lines) + "\n"


SECTIONS: tuple[str, ...] = tuple(AppConfig.model_fields)
MAX_CONFIG_BYTES = 1 << 20
