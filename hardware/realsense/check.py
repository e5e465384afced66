"""The manual check of a real D415 (``python -m hardware.realsense --check``).

Lists the connected RealSense devices (serial, USB type, firmware), opens the stream through
the driver, grabs a few frames and prints the colour intrinsics and distortion (the values
for config.toml [camera] fx, fy, cx, cy), the depth scale, the depth range seen and the frame
rate measured. It only streams: nothing is written, and the one option set is the SDK's
host-side global time (timestamps on the host clock), as the driver always does.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hardware.realsense.devices import list_devices, require_usb3, select_device
from hardware.realsense.driver import RealSenseCamera
from hardware.realsense.errors import StreamStopped
from hardware.realsense.frames import intrinsics_from_sdk
from hardware.realsense.sdk import load_sdk
from hardware.realsense.settings import RealSenseSettings
from hardware.types import Intrinsics


@dataclass(frozen=True, kw_only=True)
class CheckRequest:
    """What to open: serial ("" = the only camera), the colour and depth streams, the frames
    to drop while auto-exposure settles and to grab, the wait per frame (s), and the depth
    range to report (m)."""

    serial: str
    width: int
    height: int
    depth_width: int
    depth_height: int
    fps: int
    warmup_frames: int
    frames: int
    timeout_s: float
    depth_min: float
    depth_max: float


def run_check(req: CheckRequest, out: Callable[[str], None] = print, context: Any = None) -> None:
    """Print the check; raises HardwareFault (one line) when the camera cannot be used."""
    rs = load_sdk()
    ctx = context if context is not None else rs.context()
    devices = list_devices(rs, ctx)
    out(f"pyrealsense2 {getattr(rs, '__version__', '?')}: {len(devices)} device(s)")
    for d in devices:
        out(f"  {d.describe()}")
    device = select_device(devices, req.serial)
    require_usb3(device)
    expected = _device_color_intrinsics(rs, ctx, device.serial, req)
    settings = RealSenseSettings(
        serial=device.serial, width=req.width, height=req.height, fps=req.fps, depth_width=req.depth_width,
        depth_height=req.depth_height, depth_min=req.depth_min, depth_max=req.depth_max, timeout_s=req.timeout_s,
        warmup_frames=req.warmup_frames, filters=(), fx=expected.fx, fy=expected.fy, cx=expected.cx,
        cy=expected.cy, intrinsics_tolerance=1.0, intrinsics_source="config", playback_file="", record_file="")
    camera = RealSenseCamera(settings, context=ctx)
    try:
        camera.start()
        k, kd = camera.intrinsics, camera.depth_intrinsics
        out(f"colour {_show(k)}")
        out(f"depth  {_show(kd)}; depth scale {camera.depth_scale:.6g} m per unit")
        out(f"config.toml [camera]: width = {k.width}, height = {k.height}, fx = {k.fx:.2f}, fy = {k.fy:.2f}, "
            f"cx = {k.cx:.2f}, cy = {k.cy:.2f}")
        stamps, lo, hi, valid = [], np.inf, -np.inf, []
        start = time.monotonic()
        for _ in range(req.frames):
            f = camera.capture(req.timeout_s)
            stamps.append(f.timestamp)
            d = f.depth[f.depth > 0]
            valid.append(d.size / f.depth.size)
            if d.size:
                lo, hi = min(lo, float(d.min())), max(hi, float(d.max()))
        wall = time.monotonic() - start
    finally:
        camera.stop()
    rate, skipped = frame_rate(stamps)
    seen = f"{lo:.3f}..{hi:.3f} m" if np.isfinite(lo) else "no reading"
    out(f"{len(stamps)} frames in {wall:.2f} s: depth {seen} ({np.mean(valid):.0%} of pixels valid), "
        f"{rate:.1f} fps by frame timestamps (asked {req.fps})"
        + (f", {skipped} frame(s) skipped between them" if skipped else ""))


def frame_rate(stamps: list[float]) -> tuple[float, int]:
    """(frames per second, frames skipped) of consecutive frames' timestamps (s): the rate from
    the median interval, so a frame the host missed (a gap of two intervals) does not lower it;
    the skipped frames counted from the gaps. (0.0, 0) for fewer than two increasing stamps."""
    dt = np.diff(np.asarray(stamps, dtype=float))
    dt = dt[dt > 0]
    if dt.size == 0:
        return 0.0, 0
    step = float(np.median(dt))
    return 1.0 / step, int(np.sum(np.maximum(np.rint(dt / step) - 1, 0)))


def _device_color_intrinsics(rs: Any, ctx: Any, serial: str, req: CheckRequest) -> Intrinsics:
    """The colour intrinsics the device reports for the requested stream, read from its
    stream profiles without streaming (the driver is then told to expect exactly those)."""
    for dev in ctx.query_devices():
        if dev.get_info(rs.camera_info.serial_number) != serial:
            continue
        for sensor in dev.query_sensors():
            for p in sensor.get_stream_profiles():
                if p.stream_type() != rs.stream.color or p.fps() != req.fps:
                    continue
                v = p.as_video_stream_profile()
                if (v.width(), v.height()) == (req.width, req.height):
                    return intrinsics_from_sdk(v.get_intrinsics())
    raise StreamStopped(f"camera {serial} offers no colour {req.width}x{req.height} at {req.fps} fps; "
                        "try --width/--height/--fps of a D415 mode (1280x720 at 30)")


def _show(k: Intrinsics) -> str:
    dist = f"{k.distortion_model} {tuple(round(c, 5) for c in k.distortion)}" if k.distortion_model else "none"
    return f"{k.width}x{k.height}: fx {k.fx:.2f} fy {k.fy:.2f} cx {k.cx:.2f} cy {k.cy:.2f}; distortion {dist}"
