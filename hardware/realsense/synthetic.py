"""Synthetic D415 recordings: numpy frames written by the SDK's own software device and
recorder, so tests (and ``replay``) play files exactly as pyrealsense2 writes them.

pyrealsense2 2.59's recorder writes rosbag2 on SQLite and refuses any name but ``*.db3``; it
stores colour and depth PNG-compressed (lossless), with the intrinsics, distortion, depth
units, extrinsics and device info (serial, USB type, firmware) that the playback reports.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hardware.realsense.sdk import load_sdk
from hardware.realsense.settings import RECORD_SUFFIX
from hardware.types import Intrinsics

# How long a pushed frame may take to reach the recorder before the write fails.
_FRAME_HANDOVER_S = 10.0
# Sensor names and the product id of a D415, so a recording looks like one.
_DEPTH_SENSOR, _COLOR_SENSOR = "Stereo Module", "RGB Camera"
_D415_PRODUCT_ID = "0AD3"
_COLOR_LAYOUTS = {"rgb8": (0, 1, 2), "bgr8": (2, 1, 0)}
STREAMS = ("color", "depth")  # a D415's, in the order of a frame's (colour, depth)


@dataclass(frozen=True, kw_only=True)
class SyntheticCamera:
    """The device a synthetic recording claims to be.

    ``color`` / ``depth``: each stream's size, intrinsics and distortion (a model of
    ``Intrinsics.distortion_model``, "" = none). ``depth_scale``: metres per depth unit.
    ``T_color_depth``: the depth stream's pose in the colour camera's frame (4x4; the SDK's
    depth-to-colour extrinsics). ``usb_type``: "3.2", or "2.1" for a camera on a USB 2 link.
    ``color_format``: "rgb8" or "bgr8", as recorded. ``options``: ``{"depth" | "color": {option
    name: value}}``, read-only options each sensor registers (the settings a D415 reports:
    ``visual_preset``, ``laser_power``, ``exposure``, ...), recorded with the streams.
    """

    color: Intrinsics
    depth: Intrinsics
    depth_scale: float
    fps: int
    serial: str = "000000000415"
    name: str = "Intel RealSense D415"
    usb_type: str = "3.2"
    firmware: str = "5.16.0.1"
    color_format: str = "rgb8"
    T_color_depth: np.ndarray = field(default_factory=lambda: np.eye(4))
    options: dict = field(default_factory=dict)
    recommended_firmware: str = ""  # what the SDK would recommend ("" = it says nothing)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.depth_scale) and 0 < self.depth_scale <= 0.01):
            raise ValueError(f"SyntheticCamera.depth_scale must be in (0, 0.01] m, got {self.depth_scale}")
        if not 0 < self.fps <= 300:
            raise ValueError(f"SyntheticCamera.fps must be in (0, 300], got {self.fps}")
        if self.color_format not in _COLOR_LAYOUTS:
            raise ValueError(f"SyntheticCamera.color_format must be one of {', '.join(_COLOR_LAYOUTS)}")
        T = np.asarray(self.T_color_depth, dtype=float)
        if T.shape != (4, 4) or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6):
            raise ValueError("SyntheticCamera.T_color_depth must be a 4x4 rigid transform")


def recorded_frames(path: str | Path) -> tuple[int, int]:
    """(colour, depth) image messages in a .db3 recording (it is SQLite rosbag2)."""
    import sqlite3

    con = sqlite3.connect(f"file:{Path(path)}?mode=ro", uri=True)
    try:
        rows = con.execute("select t.name, count(*) from messages m join topics t on m.topic_id = t.id "
                           "group by t.name").fetchall()
    finally:
        con.close()
    color = sum(n for name, n in rows if name.endswith("/image/data/compressed"))
    depth = sum(n for name, n in rows if name.endswith("/image/data/compressedDepth"))
    return color, depth


def write_recording(path: str | Path, frames: Iterable[tuple[np.ndarray, np.ndarray]], camera: SyntheticCamera,
                    *, paced: bool = False, streams: tuple[str, ...] = STREAMS) -> int:
    """Write ``frames`` (colour HxWx3 uint8 RGB, depth HxW metres with 0 = no reading) as a
    recording of ``camera`` at ``camera.fps``; returns how many frames it wrote.

    ``streams``: the streams the device has, ("color", "depth") or one of them (a recording
    of that stream alone; the other one of each frame is not looked at, and may be None).
    No frames: the SDK writes a file that holds neither stream (it writes a stream's
    description with its first frame).

    ``path`` must end in .db3 and not exist (recordings are never overwritten). Depth is stored
    as depth units (rounded); a reading beyond what 16 bits of ``depth_scale`` hold is refused.

    The frames carry timestamps 1/fps apart, but the recorder files each message at the wall
    time it arrives, and a real-time playback (a recording loaded into a context as a stand-in
    camera) follows that. ``paced``: feed the frames 1/fps apart, so such a playback streams at
    fps; otherwise they are written as fast as they come (played back not in real time, as
    the driver plays files, the pace does not matter).
    """
    path = Path(path)
    if path.suffix.lower() != RECORD_SUFFIX:
        raise ValueError(f"{path}: pyrealsense2 2.59 records only to {RECORD_SUFFIX} files")
    if path.exists():
        raise FileExistsError(f"{path} exists; recordings are never overwritten")
    # The SDK's software sensor queues frames for the recorder's own thread and drops what it
    # has no room for; on a loaded machine a whole recording came out empty. So each frame is
    # handed over only once the recorder has written the one before (see _push_all).
    if not streams or set(streams) - set(STREAMS) or len(set(streams)) != len(streams):
        raise ValueError(f"streams must be some of {', '.join(STREAMS)}, each once; got {streams}")
    count = _write(path, frames, camera, paced, streams)
    color, depth = recorded_frames(path)
    if (color, depth) != tuple(count if s in streams else 0 for s in STREAMS):
        raise RuntimeError(f"{path}: the SDK's recorder wrote {color} colour and {depth} depth frames of {count}")
    return count


def _write(path: Path, frames, camera: SyntheticCamera, paced: bool, streams: tuple[str, ...]) -> int:
    rs = load_sdk()

    device = rs.software_device()
    for key, value in ((rs.camera_info.name, camera.name), (rs.camera_info.serial_number, camera.serial),
                       (rs.camera_info.usb_type_descriptor, camera.usb_type),
                       (rs.camera_info.firmware_version, camera.firmware),
                       (rs.camera_info.product_id, _D415_PRODUCT_ID), (rs.camera_info.product_line, "D400")):
        device.register_info(key, value)
    if camera.recommended_firmware:
        device.register_info(rs.camera_info.recommended_firmware_version, camera.recommended_firmware)
    sensors, profiles = {}, {}
    if "depth" in streams:
        sensors["depth"] = device.add_sensor(_DEPTH_SENSOR)
        profiles["depth"] = sensors["depth"].add_video_stream(
            _video_stream(rs, rs.stream.depth, 0, camera.depth, camera.fps, rs.format.z16, 2))
        sensors["depth"].add_read_only_option(rs.option.depth_units, float(camera.depth_scale))
        for name, value in camera.options.get("depth", {}).items():
            sensors["depth"].add_read_only_option(getattr(rs.option, name), float(value))
    if "color" in streams:
        sensors["color"] = device.add_sensor(_COLOR_SENSOR)
        profiles["color"] = sensors["color"].add_video_stream(
            _video_stream(rs, rs.stream.color, 1, camera.color, camera.fps, getattr(rs.format, camera.color_format), 3))
        for name, value in camera.options.get("color", {}).items():
            sensors["color"].add_read_only_option(getattr(rs.option, name), float(value))
    if len(profiles) == 2:
        profiles["depth"].register_extrinsics_to(profiles["color"], _extrinsics(rs, camera.T_color_depth))

    recorder = rs.recorder(str(path), device)
    count = 0
    seen = dict.fromkeys(sensors, 0)
    arrived = threading.Condition()

    def on_frame(kind: str):
        def callback(frame) -> None:  # the recorder has the frame once it reaches the sensor's callback
            with arrived:
                seen[kind] += 1
                arrived.notify_all()
        return callback

    try:
        for kind, sensor in sensors.items():
            sensor.open(profiles[kind])
            sensor.start(on_frame(kind))
        start = time.monotonic()
        for color, depth in frames:
            if paced:
                time.sleep(max(0.0, start + count / camera.fps - time.monotonic()))
            stamp_ms = count * 1000.0 / camera.fps
            if "depth" in sensors:
                _push(rs, sensors["depth"], profiles["depth"], np.ascontiguousarray(_depth_units(depth, camera)), 2,
                      stamp_ms, count)
            if "color" in sensors:
                rgb = _checked_color(color, camera)[:, :, list(_COLOR_LAYOUTS[camera.color_format])]
                _push(rs, sensors["color"], profiles["color"], np.ascontiguousarray(rgb), 3, stamp_ms, count)
            count += 1
            with arrived:  # hand over the next frame only once these are through
                if not arrived.wait_for(lambda: min(seen.values()) >= count, timeout=_FRAME_HANDOVER_S):
                    raise RuntimeError(f"{path}: the SDK's recorder took frame {count} of "
                                       + " / ".join(f"{seen[k]} {k}" for k in seen) + f" within {_FRAME_HANDOVER_S} s")
        for sensor in sensors.values():
            sensor.stop()
        for sensor in sensors.values():
            sensor.close()
    finally:
        del recorder  # the recorder writes out its queue and closes the file when released
    return count


def _video_stream(rs, kind, uid: int, k: Intrinsics, fps: int, fmt, bpp: int):
    intr = rs.intrinsics()
    intr.width, intr.height = k.width, k.height
    intr.fx, intr.fy, intr.ppx, intr.ppy = k.fx, k.fy, k.cx, k.cy
    intr.model = getattr(rs.distortion, k.distortion_model or "none")
    coeffs = list(k.distortion) + [0.0] * (5 - len(k.distortion))
    if len(coeffs) != 5:
        raise ValueError(f"SyntheticCamera: {len(k.distortion)} distortion coefficients; the SDK keeps 5")
    intr.coeffs = coeffs
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid = kind, 0, uid
    vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = k.width, k.height, fps, bpp, fmt
    vs.intrinsics = intr
    return vs


def _extrinsics(rs, T: np.ndarray):
    T = np.asarray(T, dtype=float)
    ex = rs.extrinsics()
    # The SDK keeps the rotation column-major; set it in full (identity too) so nothing is
    # left to a default.
    ex.rotation = [float(x) for x in T[:3, :3].flatten(order="F")]
    ex.translation = [float(x) for x in T[:3, 3]]
    return ex


def _checked_color(color: np.ndarray, camera: SyntheticCamera) -> np.ndarray:
    want = (camera.color.height, camera.color.width, 3)
    if color.dtype != np.uint8 or color.shape != want:
        raise ValueError(f"colour frame must be {want} uint8, got {color.shape} {color.dtype}")
    return color


def _depth_units(depth: np.ndarray, camera: SyntheticCamera) -> np.ndarray:
    want = (camera.depth.height, camera.depth.width)
    if depth.shape != want:
        raise ValueError(f"depth frame must be {want}, got {depth.shape}")
    d = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0) / camera.depth_scale
    units = np.rint(d)
    if units.max(initial=0) > 65535:
        raise ValueError(f"depth {float(np.nanmax(depth)):.3f} m exceeds 65535 units of {camera.depth_scale} m")
    return units.astype(np.uint16)


def _push(rs, sensor, profile, pixels: np.ndarray, bpp: int, stamp_ms: float, number: int) -> None:
    f = rs.software_video_frame()
    f.pixels = pixels
    f.bpp = bpp
    f.stride = pixels.shape[1] * bpp
    f.timestamp = stamp_ms
    f.domain = rs.timestamp_domain.hardware_clock
    f.frame_number = number
    f.profile = profile.as_video_stream_profile()
    sensor.on_video_frame(f)
