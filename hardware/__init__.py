"""Hardware layer: interfaces, data types, drivers (RealSense, UR5e) and the MuJoCo twin.

This package never imports ``tso_app``, ``policies`` or ``calibration``.
"""

from hardware.errors import (
    CameraTimeout,
    HardwareFault,
    ProtectiveStop,
    RobotDisconnected,
    EmergencyStop,
    DriverUnavailable,
)
from hardware.interfaces import Camera, Robot
from hardware.types import Intrinsics, JointTrajectory, RGBDFrame, RobotMode, RobotStatus

__all__ = [
    "Camera",
    "Robot",
    "Intrinsics",
    "JointTrajectory",
    "RGBDFrame",
    "RobotMode",
    "RobotStatus",
    "HardwareFault",
    "CameraTimeout",
    "ProtectiveStop",
    "EmergencyStop",
    "RobotDisconnected",
    "DriverUnavailable",
]
