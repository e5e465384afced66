"""The numbers a UR e-Series controller reports over RTDE and the dashboard, by name.

Both the UR5e driver (which reads them through ur-rtde) and the UR controller emulator of the
twin (which serves them) use these, so the two can never disagree on what a code means.
Values are Universal Robots' (RTDE guide, ur-rtde 1.6.5 headers).
"""

from __future__ import annotations

import enum


class SafetyMode(enum.IntEnum):
    """``safety_mode`` (RTDE) / ``getSafetyMode()``."""

    NORMAL = 1
    REDUCED = 2
    PROTECTIVE_STOP = 3
    RECOVERY = 4
    SAFEGUARD_STOP = 5
    SYSTEM_EMERGENCY_STOP = 6
    ROBOT_EMERGENCY_STOP = 7
    VIOLATION = 8
    FAULT = 9
    VALIDATE_JOINT_ID = 10
    UNDEFINED_SAFETY_MODE = 11


# ``safety_status`` (RTDE, PolyScope 5.5 on) / the dashboard's ``safetystatus``: the safety
# mode, told more precisely. 12 and 13 exist only here: PolyScope 5 reports both as a safeguard
# stop in ``safety_mode`` (UR's ur_dashboard_msgs/SafetyMode). Values above 13 belong to later
# software (PolyScope X) and are not named here.
SafetyStatus = enum.IntEnum("SafetyStatus", {
    **{m.name: m.value for m in SafetyMode},
    "AUTOMATIC_MODE_SAFEGUARD_STOP": 12,
    "SYSTEM_THREE_POSITION_ENABLING_STOP": 13,
})


# What a person does about each status that is not normal (the fault lines end with it).
SAFETY_STATUS_HINTS: dict[SafetyStatus, str] = {
    SafetyStatus.REDUCED: "a safety plane or input switched the controller to reduced mode",
    SafetyStatus.PROTECTIVE_STOP: "look at the cell, remove the cause, then unlock it",
    SafetyStatus.RECOVERY: "a joint is outside its safety limit: move it back in on the pendant",
    SafetyStatus.SAFEGUARD_STOP: "a safeguard input (light curtain, door) is open",
    SafetyStatus.SYSTEM_EMERGENCY_STOP: "an external emergency stop is pressed",
    SafetyStatus.ROBOT_EMERGENCY_STOP: "the pendant's emergency stop is pressed",
    SafetyStatus.VIOLATION: "the safety system found a violation: see the pendant's log",
    SafetyStatus.FAULT: "the safety system found a fault: see the pendant's log, restart the safety system",
    SafetyStatus.AUTOMATIC_MODE_SAFEGUARD_STOP: "the automatic-mode safeguard input is open",
    SafetyStatus.SYSTEM_THREE_POSITION_ENABLING_STOP: "the three-position enabling device was released",
}


def safety_status_from_dashboard(reply: str) -> SafetyStatus | None:
    """The status in a ``safetystatus`` reply ("Safetystatus: PROTECTIVE_STOP"); None if it
    names none UR defined for PolyScope 5."""
    name = str(reply).split(":", 1)[-1].strip().upper()
    try:
        return SafetyStatus[name]
    except KeyError:
        return None


def describe_safety_status(status: SafetyStatus) -> str:
    """'SYSTEM_THREE_POSITION_ENABLING_STOP (13): the three-position enabling device was released'."""
    hint = SAFETY_STATUS_HINTS.get(status, "")
    return f"{status.name} ({int(status)})" + (f": {hint}" if hint else "")


# A UR5e's dashboard answers "get robot model" with this (UR5, UR10 ...: the e-Series and the
# CB3 answer alike; the software major version tells them apart).
ROBOT_MODEL = "UR5"
POLYSCOPE_MAJOR = 5


EMERGENCY_STOP_MODES = frozenset({SafetyMode.SYSTEM_EMERGENCY_STOP, SafetyMode.ROBOT_EMERGENCY_STOP})


class ControllerRobotMode(enum.IntEnum):
    """``robot_mode`` (RTDE) / ``getRobotMode()``: the arm's power state, not the driver's."""

    NO_CONTROLLER = -1
    DISCONNECTED = 0
    CONFIRM_SAFETY = 1
    BOOTING = 2
    POWER_OFF = 3
    POWER_ON = 4
    IDLE = 5  # powered, brakes engaged
    BACKDRIVE = 6
    RUNNING = 7  # powered, brakes released: the only mode that moves
    UPDATING_FIRMWARE = 8


class RuntimeState(enum.IntEnum):
    """``runtime_state``: the state of the program on the controller (ur-rtde's control script)."""

    STOPPING = 0
    STOPPED = 1
    PLAYING = 2
    PAUSING = 3
    PAUSED = 4
    RESUMING = 5


class SafetyStatusBit(enum.IntEnum):
    """Bit numbers of ``safety_status_bits``."""

    NORMAL_MODE = 0
    REDUCED_MODE = 1
    PROTECTIVE_STOPPED = 2
    RECOVERY_MODE = 3
    SAFEGUARD_STOPPED = 4
    SYSTEM_EMERGENCY_STOPPED = 5
    ROBOT_EMERGENCY_STOPPED = 6
    EMERGENCY_STOPPED = 7
    VIOLATION = 8
    FAULT = 9
    STOPPED_DUE_TO_SAFETY = 10


class RobotStatusBit(enum.IntEnum):
    """Bit numbers of ``robot_status_bits``."""

    POWER_ON = 0
    PROGRAM_RUNNING = 1
    TEACH_BUTTON_PRESSED = 2
    POWER_BUTTON_PRESSED = 3


def safety_mode_name(code: int) -> str:
    """'protective stop' for 3; 'code 42' for a value UR has not defined."""
    try:
        return SafetyMode(code).name.lower().replace("_", " ")
    except ValueError:
        return f"code {code}"


def robot_mode_name(code: int) -> str:
    try:
        return ControllerRobotMode(code).name.lower().replace("_", " ")
    except ValueError:
        return f"code {code}"


def safety_status_bits(mode: SafetyMode) -> int:
    """The ``safety_status_bits`` word a controller reports in ``mode``."""
    bits = {
        SafetyMode.NORMAL: [SafetyStatusBit.NORMAL_MODE],
        SafetyMode.REDUCED: [SafetyStatusBit.REDUCED_MODE],
        SafetyMode.PROTECTIVE_STOP: [SafetyStatusBit.PROTECTIVE_STOPPED, SafetyStatusBit.STOPPED_DUE_TO_SAFETY],
        SafetyMode.RECOVERY: [SafetyStatusBit.RECOVERY_MODE],
        SafetyMode.SAFEGUARD_STOP: [SafetyStatusBit.SAFEGUARD_STOPPED, SafetyStatusBit.STOPPED_DUE_TO_SAFETY],
        SafetyMode.SYSTEM_EMERGENCY_STOP: [SafetyStatusBit.SYSTEM_EMERGENCY_STOPPED, SafetyStatusBit.EMERGENCY_STOPPED,
                                           SafetyStatusBit.STOPPED_DUE_TO_SAFETY],
        SafetyMode.ROBOT_EMERGENCY_STOP: [SafetyStatusBit.ROBOT_EMERGENCY_STOPPED, SafetyStatusBit.EMERGENCY_STOPPED,
                                          SafetyStatusBit.STOPPED_DUE_TO_SAFETY],
        SafetyMode.VIOLATION: [SafetyStatusBit.VIOLATION, SafetyStatusBit.STOPPED_DUE_TO_SAFETY],
        SafetyMode.FAULT: [SafetyStatusBit.FAULT, SafetyStatusBit.STOPPED_DUE_TO_SAFETY],
    }.get(mode, [])
    word = 0
    for b in bits:
        word |= 1 << int(b)
    return word


def bit_set(word: int, bit: int) -> bool:
    return bool((int(word) >> int(bit)) & 1)
