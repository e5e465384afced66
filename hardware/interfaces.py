"""The two device interfaces every driver (real or twin) implements."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from hardware.types import DeviceIdentity, GuardStop, JointTrajectory, RGBDFrame, RobotStatus


@runtime_checkable
class Camera(Protocol):
    def start(self) -> None:
        """Open the device. Raises HardwareFault with a one-line reason on failure."""

    def capture(self, timeout_s: float = 2.0) -> RGBDFrame:
        """One aligned RGB-D frame. Raises CameraTimeout when none arrives in time."""

    def stop(self) -> None:
        """Release the device; safe to call twice."""


@runtime_checkable
class Robot(Protocol):
    def connect(self) -> None:
        """Connect to the controller. Raises RobotDisconnected on failure (never blocks forever)."""

    def status(self) -> RobotStatus: ...

    def joint_positions(self) -> np.ndarray:
        """Measured joint positions (6,), radians."""

    def flange_pose(self) -> np.ndarray:
        """T_base_flange (4x4) at the measured joints."""

    last_guard_stop: GuardStop | None
    """Set by execute() when its push guard ended a push segment early (None otherwise)."""

    identity: DeviceIdentity | None
    """Which arm this is (model, serial, firmware), read from it at connect; None before."""

    def execute(self, trajectory: JointTrajectory) -> np.ndarray:
        """Follow the trajectory to its end and return the measured final joints; or, when a
        push segment's pushing force passes the driver's push guard, stop there (no fault),
        hold, set ``last_guard_stop`` and return the joints where the arm holds: the rest of
        the trajectory was not run and the caller must move the arm off.

        Raises ProtectiveStop / EmergencyStop / RobotDisconnected; after any raise the robot
        is stopped. The caller has already passed the trajectory through the safety gate.
        """

    def stop(self) -> None:
        """Stop motion now (decelerate to rest). Safe in any state."""

    def disconnect(self) -> None: ...
