"""The settings the motion planner and the safety gate are built with (one class each).

Built from the config in one place (``tso_app.cell.planning_settings``); neither keeps default
values of its own. Units are SI: metres, seconds, radians (the config's degrees are converted
there). Values that are fixed by this implementation, not the config, are module constants.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hardware.types import JointLimits

# Tool acceleration along a Cartesian part of a plan, m/s^2.
CARTESIAN_ACC = 0.5
# Time between two trajectory points, s (the robot interpolates between them).
SAMPLE_DT = 0.02


def _finite_positive(owner: str, **values: float) -> None:
    for name, v in values.items():
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{owner}.{name} must be a finite number > 0, got {v!r}")


@dataclass(frozen=True, kw_only=True)
class MotionLimits:
    """The [motion] section: how pushes become tool paths."""

    push_speed: float  # m/s along the push (and while descending / lifting among the objects)
    transfer_speed: float  # m/s elsewhere
    approach_height: float  # m above the table for moves between pushes
    waypoint_spacing: float  # m between interpolated IK waypoints
    ik_position_tolerance: float  # m
    ik_orientation_tolerance: float  # rad
    tool_yaw: float  # rad, the tool's fixed yaw about the table's vertical

    def __post_init__(self) -> None:
        _finite_positive("MotionLimits", push_speed=self.push_speed, transfer_speed=self.transfer_speed,
                         approach_height=self.approach_height, waypoint_spacing=self.waypoint_spacing,
                         ik_position_tolerance=self.ik_position_tolerance,
                         ik_orientation_tolerance=self.ik_orientation_tolerance)
        if not math.isfinite(self.tool_yaw):
            raise ValueError(f"MotionLimits.tool_yaw must be finite, got {self.tool_yaw!r}")

    @property
    def ik_orientation_tolerance_deg(self) -> float:
        return math.degrees(self.ik_orientation_tolerance)


@dataclass(frozen=True, kw_only=True)
class SafetyLimits:
    """The [safety] section as the gate reads it: the workspace box (table frame, m) that
    every tool point stays inside, the table clearance (m) of everything but the fingertip
    while pushing, and the joint limits."""

    workspace_min: tuple[float, float, float]
    workspace_max: tuple[float, float, float]
    table_clearance: float
    joints: JointLimits

    def __post_init__(self) -> None:
        lo = np.asarray(self.workspace_min, dtype=float)
        hi = np.asarray(self.workspace_max, dtype=float)
        if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError("SafetyLimits: the workspace box needs 3 finite values per corner")
        if np.any(hi <= lo):
            raise ValueError("SafetyLimits: workspace_max must be above workspace_min on every axis")
        if not (math.isfinite(self.table_clearance) and self.table_clearance >= 0):
            raise ValueError(f"SafetyLimits.table_clearance must be finite and >= 0, got {self.table_clearance!r}")
        object.__setattr__(self, "workspace_min", tuple(float(x) for x in lo))
        object.__setattr__(self, "workspace_max", tuple(float(x) for x in hi))

    @property
    def box(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array(self.workspace_min), np.array(self.workspace_max)


@dataclass(frozen=True, kw_only=True)
class PlanningSettings:
    motion: MotionLimits
    safety: SafetyLimits
