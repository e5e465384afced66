"""Hardware faults. Any of these ends a run in the safe state (exit code 3)."""


class HardwareFault(RuntimeError):
    """A camera or robot fault. The message is one line a person can act on."""


class CameraTimeout(HardwareFault):
    """No frame arrived within the configured timeout."""


class ProtectiveStop(HardwareFault):
    """The robot stopped itself (contact force or safety limit)."""


class EmergencyStop(HardwareFault):
    """An emergency stop is engaged."""


class RobotDisconnected(HardwareFault):
    """The connection to the robot controller was lost or could not be made."""


class MotionRefused(HardwareFault):
    """The driver refused a trajectory before moving (its own precondition checks failed).
    The robot has not moved; the message says which check and where."""


class OutsideSafetyLimits(MotionRefused):
    """The robot controller's own safety limits (its joint limits, safety planes) refuse the
    trajectory, asked before moving: nothing moved. The app treats it as a refused plan (exit 4,
    for a person to look), not as a fault; the message names the waypoint and the limit."""


class DriverUnavailable(ValueError):
    """The configured driver does not exist or cannot be used here (bad input, exit code 2)."""
