"""Push (table frame) -> the tool's Cartesian path, part by part.

A push's fingertip path is, per contact segment: approach (straight across at the approach
height from above the previous segment's end; the first one comes from the observation pose
in joint space, see the planner), descend straight down onto the segment's first point, push
along it, lift straight up. Every part is interpolated at most ``waypoint_spacing`` apart.

The tool points straight down (along -z of the table) with a fixed yaw about the vertical,
``motion.tool_yaw``. Why fixed rather than turned with the push direction: the flange and
camera are at least the rod length (0.15 m) above the fingertip, far above the objects
(<= 0.04 m tall), so the push direction never brings them near the clutter; a fixed yaw keeps
wrist 3 near its home angle (no 180 deg wrist turns between pushes in opposite directions)
and the camera in the same orientation as at the observation pose.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from hardware.types import Segment
from tso_app.motion.settings import MotionLimits

# A part's highest point stays this far above the tallest contact point when that is above
# the approach height (a push over a tall target).
ABOVE_CONTACT = 0.01


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def tool_rotation_table(tool_yaw: float) -> np.ndarray:
    """R_table_tool: tool z straight down (-z of the table), tool x at the yaw (rad) about z."""
    return _rz(tool_yaw) @ np.diag([1.0, -1.0, -1.0])


def fingertip_target(T_base_table: np.ndarray, p_table: np.ndarray, tool_yaw: float) -> np.ndarray:
    """T_base_fingertip for a fingertip-centre point in the table frame."""
    T = np.eye(4)
    T[:3, :3] = tool_rotation_table(tool_yaw)
    T[:3, 3] = p_table
    return T_base_table @ T


def interpolate_line(a: np.ndarray, b: np.ndarray, spacing: float) -> np.ndarray:
    """Points from a to b (both included) at most ``spacing`` apart."""
    n = max(1, int(math.ceil(float(np.linalg.norm(b - a)) / spacing - 1e-9)))
    return a + np.linspace(0.0, 1.0, n + 1)[:, None] * (b - a)


def interpolate_polyline(points: np.ndarray, spacing: float) -> np.ndarray:
    """Each edge interpolated at most ``spacing`` apart; repeated points are dropped (a
    zero-length edge would give the joint path two knots at one path position)."""
    out = [points[:1]]
    for a, b in zip(points[:-1], points[1:]):
        if np.linalg.norm(b - a) > 1e-9:
            out.append(interpolate_line(a, b, spacing)[1:])
    return np.concatenate(out, axis=0)


class ToolPart(NamedTuple):
    """One Cartesian part of a push: its label, fingertip points (table frame), speed limit."""

    segment: Segment
    points: np.ndarray  # K x 3
    speed: float  # m/s


def push_tool_parts(segments, motion: MotionLimits) -> list[ToolPart]:
    """The Cartesian parts of a push with these contact segments (each K x 3, table frame).
    Raises ValueError for a contact segment of zero length."""
    parts: list[ToolPart] = []
    prev_above: np.ndarray | None = None
    spacing = motion.waypoint_spacing
    for seg in segments:
        z_safe = max(motion.approach_height, float(seg[:, 2].max()) + ABOVE_CONTACT)
        above_start = np.array([seg[0, 0], seg[0, 1], z_safe])
        above_end = np.array([seg[-1, 0], seg[-1, 1], z_safe])
        if prev_above is not None and np.linalg.norm(above_start - prev_above) > 1e-9:
            parts.append(ToolPart(Segment.APPROACH, interpolate_line(prev_above, above_start, spacing),
                                  motion.transfer_speed))
        parts.append(ToolPart(Segment.DESCEND, interpolate_line(above_start, seg[0], spacing), motion.push_speed))
        path = interpolate_polyline(seg, spacing)
        if len(path) < 2:
            raise ValueError("push: contact path has zero length")
        parts.append(ToolPart(Segment.PUSH, path, motion.push_speed))
        parts.append(ToolPart(Segment.LIFT, interpolate_line(seg[-1], above_end, spacing), motion.push_speed))
        prev_above = above_end
    return parts
