"""The dashboard server (port 29999): one text line in, one text line out, as PolyScope 5.

The commands a ur-rtde client and the UR5e driver send, with the replies ur-rtde parses
(``DashboardClient`` compares some of them exactly: "Stopped", "Protective stop releasing").
In local control (the ``remote_off`` fault) the commands that would change the robot's state
are refused, as PolyScope refuses them when the pendant is not in Remote Control.
"""

from __future__ import annotations

from typing import Protocol

from hardware.sim.ur_controller.faults import SafetyState
from hardware.ur5e.codes import ControllerRobotMode, SafetyMode

BANNER = "Connected: Universal Robots Dashboard Server"
NOT_REMOTE = "Command is not allowed due to safety reasons. Switch to Remote Control on the Teach Pendant"

_REMOTE_ONLY = ("power on", "power off", "brake release", "play", "stop", "pause", "unlock protective stop",
                "load ", "restart safety", "shutdown")


class DashboardHost(Protocol):
    safety: SafetyState
    version_text: str
    serial_number: str
    robot_model: str

    @property
    def program_running(self) -> bool: ...

    def stop_program(self, why: str) -> None: ...

    def unlock_protective_stop(self) -> str: ...

    def power(self, on: bool) -> None: ...

    def release_brakes(self) -> None: ...


def answer(line: str, host: DashboardHost) -> tuple[str, bool]:
    """(reply, close the connection after it) for one request line."""
    cmd = line.strip()
    low = cmd.lower()
    s = host.safety
    if not s.remote_control and low.startswith(_REMOTE_ONLY):
        return NOT_REMOTE, False
    if low == "polyscopeversion":
        return host.version_text, False
    if low == "get serial number":
        return host.serial_number, False
    if low == "get robot model":
        return host.robot_model, False
    if low == "is in remote control":
        return "true" if s.remote_control else "false", False
    if low == "robotmode":
        return f"Robotmode: {s.robot_mode.name}", False
    if low == "safetymode":
        return f"Safetymode: {s.mode.name}", False
    if low == "safetystatus":
        return f"Safetystatus: {s.status.name}", False
    if low == "running":
        return f"Program running: {'true' if host.program_running else 'false'}", False
    if low == "programstate":
        return ("PLAYING rtde_control" if host.program_running else "STOPPED <unnamed>"), False
    if low == "get loaded program":
        return "No program loaded", False
    if low == "isprogramsaved":
        return "false <unnamed>", False
    if low == "stop":
        host.stop_program("stopped from the dashboard")
        return "Stopped", False
    if low == "play":
        return "Failed to execute: play", False
    if low == "pause":
        return "Failed to execute: pause", False
    if low == "unlock protective stop":
        return host.unlock_protective_stop(), False
    if low == "close safety popup":
        return "closing safety popup", False
    if low == "close popup":
        return "closing popup", False
    if low.startswith("popup "):
        return "showing popup", False
    if low.startswith("addtolog "):
        return "Added log message", False
    if low == "power on":
        if s.mode in (SafetyMode.ROBOT_EMERGENCY_STOP, SafetyMode.SYSTEM_EMERGENCY_STOP):
            return "Failed to execute: power on (emergency stop engaged)", False
        host.power(True)
        return "Powering on", False
    if low == "power off":
        host.power(False)
        return "Powering off", False
    if low == "brake release":
        if s.robot_mode not in (ControllerRobotMode.IDLE, ControllerRobotMode.RUNNING):
            return "Failed to execute: brake release (the arm is not powered on)", False
        host.release_brakes()
        return "Brake releasing", False
    if low == "restart safety":
        return "Restarting safety", False
    if low.startswith("setuserrole"):
        return "Setting user role: " + cmd.split(" ", 1)[-1], False
    if low == "quit":
        return "Disconnected", True
    return f"could not understand: '{cmd}'", False
