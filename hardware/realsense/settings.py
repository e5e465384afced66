"""RealSenseSettings: everything the D415 driver needs, built from the config in one place
(tso_app.cell). Importing this module never imports pyrealsense2.

Fixed choices of the implementation (not settings a person tunes) are the named constants
below.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from hardware.types import Intrinsics

# The SDK filters the driver knows, in the order it applies them (the SDK's recommended
# order; spatial and temporal run on disparity, hole filling last).
FILTERS: tuple[str, ...] = ("spatial", "temporal", "hole_filling")
# Frame rates a D415 offers (colour and depth); a live stream must use one of these.
D415_FPS: tuple[int, ...] = (6, 15, 30, 60, 90)
# What pyrealsense2 2.59 writes (rosbag2 on SQLite) and what it reads: .db3, and the legacy
# ROS1 .bag that earlier SDK versions wrote.
RECORD_SUFFIX = ".db3"
PLAYBACK_SUFFIXES: tuple[str, ...] = (".db3", ".bag")


INTRINSICS_SOURCES = ("device", "config")
MAX_LASER_POWER_MW = 360.0  # a D415's laser power range


@dataclass(frozen=True, kw_only=True)
class RealSenseSettings:
    """The D415 driver's settings; SI units, pixels for images.

    ``serial``: the camera's serial number; "" = the only one connected (more than one is then
    refused, listing them). ``width`` x ``height`` at ``fps``: the colour stream, which the
    frames are delivered in (depth is aligned to it). ``depth_width`` x ``depth_height``: the
    depth stream (a D415: 1280x720 or 848x480). Depth outside [``depth_min``, ``depth_max``] m
    reads 0 (no reading). ``timeout_s``: the longest wait for a frame (starting, and a capture
    not given its own).
    ``warmup_frames``: frames dropped after a live start while auto-exposure settles.
    ``filters``: SDK post-processing of depth, names from ``FILTERS``.
    ``fx``, ``fy``, ``cx``, ``cy``: the colour intrinsics the config expects at width x height;
    with ``intrinsics_source`` "config" the device's must agree within ``intrinsics_tolerance``
    px; with "device" the device's are used as they are (the calibration file is then what the
    camera is checked against, by the app).
    ``playback_file``: play this recording (.db3, or a legacy .bag) instead of a camera; ""
    = live. ``record_file``: a live run writes its streams here (.db3, never overwritten);
    "" = no recording.
    """

    serial: str
    width: int
    height: int
    fps: int
    depth_width: int
    depth_height: int
    depth_min: float
    depth_max: float
    timeout_s: float
    warmup_frames: int
    filters: tuple[str, ...]
    fx: float
    fy: float
    cx: float
    cy: float
    intrinsics_tolerance: float
    # "device": the device's own colour intrinsics are used as they are; "config": they must
    # agree with fx..cy within intrinsics_tolerance (IntrinsicsMismatch otherwise)
    intrinsics_source: str
    playback_file: str
    record_file: str
    # Pinned on a live camera (hardware.realsense.pinning): the depth visual preset (a built-in
    # one by name, or a .json preset file), the laser power (mW), and the colour exposure, gain
    # and white balance locked after the warm-up (0: at what auto-exposure reached then).
    preset: str = "Default"
    laser_power: float = 150.0
    color_exposure: float = 0.0
    color_gain: float = 0.0
    white_balance: float = 0.0

    def __post_init__(self) -> None:
        name = type(self).__name__
        for f in ("width", "height", "depth_width", "depth_height", "fps", "warmup_frames"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, int):
                raise ValueError(f"{name}.{f} must be an integer, got {v!r}")
        for f in ("width", "height", "depth_width", "depth_height"):
            if not 0 < getattr(self, f) <= 4096:
                raise ValueError(f"{name}.{f} must be in (0, 4096] px, got {getattr(self, f)}")
        if self.fps not in D415_FPS:
            raise ValueError(f"{name}.fps must be one of {', '.join(map(str, D415_FPS))}, got {self.fps}")
        if not 0 <= self.warmup_frames <= 300:
            raise ValueError(f"{name}.warmup_frames must be in [0, 300], got {self.warmup_frames}")
        for f in ("depth_min", "depth_max", "timeout_s", "fx", "fy", "cx", "cy", "intrinsics_tolerance"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{name}.{f} must be a finite number, got {v!r}")
        if not 0 <= self.depth_min < self.depth_max <= 20:
            raise ValueError(f"{name}: need 0 <= depth_min < depth_max <= 20 m, "
                             f"got depth_min = {self.depth_min}, depth_max = {self.depth_max}")
        if not 0 < self.timeout_s <= 60:
            raise ValueError(f"{name}.timeout_s must be in (0, 60] s, got {self.timeout_s}")
        for f in ("fx", "fy"):
            if getattr(self, f) <= 0:
                raise ValueError(f"{name}.{f} must be > 0 px, got {getattr(self, f)}")
        if not 0 <= self.cx <= self.width:
            raise ValueError(f"{name}.cx must be inside the image [0, width = {self.width}], got {self.cx}")
        if not 0 <= self.cy <= self.height:
            raise ValueError(f"{name}.cy must be inside the image [0, height = {self.height}], got {self.cy}")
        from hardware.realsense.pinning import preset_kind

        try:
            preset_kind(self.preset)
        except ValueError as e:
            raise ValueError(f"{name}.preset: {e}") from None
        if not (isinstance(self.laser_power, (int, float)) and math.isfinite(self.laser_power)
                and 0 <= self.laser_power <= MAX_LASER_POWER_MW):
            raise ValueError(f"{name}.laser_power must be in [0, {MAX_LASER_POWER_MW:g}] mW, got {self.laser_power!r}")
        for f in ("color_exposure", "color_gain", "white_balance"):
            v = getattr(self, f)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}.{f} must be a finite number >= 0 (0: locked after the warm-up), got {v!r}")
        if self.intrinsics_source not in INTRINSICS_SOURCES:
            raise ValueError(f"{name}.intrinsics_source must be one of {', '.join(INTRINSICS_SOURCES)}, got "
                             f"{self.intrinsics_source!r}")
        if not 0 < self.intrinsics_tolerance <= 100:
            raise ValueError(f"{name}.intrinsics_tolerance must be in (0, 100] px, got {self.intrinsics_tolerance}")
        if not isinstance(self.filters, tuple) or any(not isinstance(f, str) for f in self.filters):
            raise ValueError(f"{name}.filters must be a tuple of names, got {self.filters!r}")
        unknown = [f for f in self.filters if f not in FILTERS]
        if unknown:
            raise ValueError(f"{name}.filters: unknown {unknown[0]!r}; choose from {', '.join(FILTERS)}")
        if len(set(self.filters)) != len(self.filters):
            raise ValueError(f"{name}.filters names a filter twice: {self.filters!r}")
        for f in ("serial", "playback_file", "record_file"):
            if not isinstance(getattr(self, f), str):
                raise ValueError(f"{name}.{f} must be a string, got {getattr(self, f)!r}")
        if self.serial != self.serial.strip():
            raise ValueError(f"{name}.serial has spaces around it: {self.serial!r}")
        if self.playback_file and self.record_file:
            raise ValueError(f"{name}: playback_file and record_file are both set; "
                             "a recording is made from a live camera only")
        if self.playback_file and Path(self.playback_file).suffix.lower() not in PLAYBACK_SUFFIXES:
            raise ValueError(f"{name}.playback_file must end in {' or '.join(PLAYBACK_SUFFIXES)}, "
                             f"got {self.playback_file!r}")
        if self.record_file and Path(self.record_file).suffix.lower() != RECORD_SUFFIX:
            raise ValueError(f"{name}.record_file must end in {RECORD_SUFFIX} (pyrealsense2 2.59 writes "
                             f"rosbag2 SQLite files only), got {self.record_file!r}")

    @property
    def live(self) -> bool:
        return not self.playback_file

    @property
    def expected_intrinsics(self) -> Intrinsics:
        """The colour intrinsics the config expects (no distortion known there)."""
        return Intrinsics(self.width, self.height, float(self.fx), float(self.fy), float(self.cx), float(self.cy))
