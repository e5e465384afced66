"""From SDK objects to the app's plain data: intrinsics, RGB colour, depth in metres.

Pure functions over pyrealsense2 objects; the module itself imports no SDK, so the driver and
the synthetic recordings share it without loading pyrealsense2 early.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hardware.types import Intrinsics

# SDK colour formats a frame may come in (live we ask for rgb8; a recording keeps what it was
# recorded in) and how to get RGB out of each: channel order and channel count.
_COLOR_LAYOUTS: dict[str, tuple[tuple[int, int, int], int]] = {
    "rgb8": ((0, 1, 2), 3), "bgr8": ((2, 1, 0), 3), "rgba8": ((0, 1, 2), 4), "bgra8": ((2, 1, 0), 4),
}


def enum_name(value: Any) -> str:
    """'format.rgb8' -> 'rgb8', 'distortion.inverse_brown_conrady' -> 'inverse_brown_conrady'."""
    return str(value).rsplit(".", 1)[-1]


def intrinsics_from_sdk(intr: Any) -> Intrinsics:
    """An ``rs.intrinsics`` as Intrinsics, with the distortion model and coefficients."""
    model = enum_name(intr.model)
    coeffs = tuple(float(c) for c in intr.coeffs)
    if model == "none":
        model, coeffs = "", ()
    return Intrinsics(int(intr.width), int(intr.height), float(intr.fx), float(intr.fy), float(intr.ppx),
                      float(intr.ppy), coeffs, model)


def color_supported(format_name: str) -> bool:
    return format_name in _COLOR_LAYOUTS


def color_rgb(frame: Any) -> np.ndarray:
    """HxWx3 uint8 RGB copy of a colour frame (rgb8, bgr8, rgba8 or bgra8)."""
    name = enum_name(frame.get_profile().format())
    if name not in _COLOR_LAYOUTS:
        raise ValueError(f"colour format {name} is not one of {', '.join(_COLOR_LAYOUTS)}")
    order, channels = _COLOR_LAYOUTS[name]
    data = np.asanyarray(frame.get_data())
    data = data.reshape(frame.get_height(), frame.get_width(), channels)
    return np.ascontiguousarray(data[:, :, list(order)], dtype=np.uint8)


def depth_metres(frame: Any, depth_scale: float, depth_min: float, depth_max: float) -> np.ndarray:
    """HxW float32 metres of a z16 depth frame; 0 (no reading) stays 0, readings outside
    [depth_min, depth_max] become 0."""
    raw = np.asanyarray(frame.get_data()).reshape(frame.get_height(), frame.get_width())
    depth = raw.astype(np.float32) * np.float32(depth_scale)
    depth[(raw == 0) | (depth < depth_min) | (depth > depth_max)] = 0.0
    return depth
