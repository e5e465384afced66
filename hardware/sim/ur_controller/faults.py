"""The emulated controller's safety state and the faults a test can inject into it.

Safety faults (what the controller's safety system reports):
  - ``protective_stop``: the arm stops and holds; the program stops; ``safety_mode`` 3. Raised
    by a real contact in the twin (force above the limit) or injected. Cleared by the dashboard
    command "unlock protective stop", which the controller refuses until ``unlock_delay_s``
    after the stop (as a real e-Series does), or by clearing the injected fault.
  - ``emergency_stop``: the arm stops; the program stops; ``safety_mode`` 7 (robot emergency
    stop); the arm is powered off. Only clearing the fault (a person releasing the button and
    powering on) ends it.
  - ``reduced_mode``: the safety system switched to reduced mode (``safety_mode`` 2; a safety
    input or plane would do this). The emulated arm is not slowed; a driver must not start.
  - ``enabling_stop``: the three-position enabling device was released (PolyScope 5.5 on):
    ``safety_mode`` 5 (safeguard stop), ``safety_status`` 13 (system three-position enabling
    stop), the arm stops. Only clearing the fault (the device pressed again) ends it.
  - ``remote_off``: the pendant is in local control: the dashboard says so and the script port
    ignores programs.
Connection faults (what the network does):
  - ``drop``: every connection closes and the ports refuse new ones, as a pulled cable would
    look to a client that reconnects.
  - ``silent``: the controller stops answering: connections stay open, nothing is sent, and new
    connections are accepted and never answered.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from hardware.ur5e.codes import ControllerRobotMode, SafetyMode, SafetyStatus, safety_status_bits


class Fault(str, enum.Enum):
    PROTECTIVE_STOP = "protective_stop"
    EMERGENCY_STOP = "emergency_stop"
    REDUCED_MODE = "reduced_mode"
    ENABLING_STOP = "enabling_stop"
    REMOTE_OFF = "remote_off"
    DROP = "drop"
    SILENT = "silent"


def parse_fault(name: str) -> Fault:
    try:
        return Fault(name)
    except ValueError:
        raise ValueError(f"unknown fault {name!r}; choose one of {', '.join(f.value for f in Fault)}") from None


UNLOCK_REFUSED = ("Cannot unlock protective stop until 5s after occurrence. "
                  "Always inspect cause of protective stop before unlocking")


@dataclass
class SafetyState:
    """What the controller's safety system and power state report, and why."""

    mode: SafetyMode = SafetyMode.NORMAL
    robot_mode: ControllerRobotMode = ControllerRobotMode.RUNNING
    remote_control: bool = True
    stopped_at: float = 0.0  # when the last protective stop happened (time.monotonic)
    reason: str = ""
    silent: bool = False
    dropped: bool = False
    protective_stops: int = 0
    enabling_stop: bool = False  # the safeguard stop is the three-position enabling device's

    @property
    def status(self) -> SafetyStatus:
        """``safety_status``: the safety mode, told more precisely."""
        if self.enabling_stop and self.mode == SafetyMode.SAFEGUARD_STOP:
            return SafetyStatus.SYSTEM_THREE_POSITION_ENABLING_STOP
        return SafetyStatus(int(self.mode))

    @property
    def normal(self) -> bool:
        return self.mode == SafetyMode.NORMAL and self.robot_mode == ControllerRobotMode.RUNNING

    @property
    def may_move(self) -> bool:
        """The arm follows its program (normal or reduced mode, powered, brakes released)."""
        return self.mode in (SafetyMode.NORMAL, SafetyMode.REDUCED) and self.robot_mode == ControllerRobotMode.RUNNING

    @property
    def status_bits(self) -> int:
        return safety_status_bits(self.mode)

    def protective_stop(self, now: float, reason: str) -> bool:
        """Enter a protective stop (False if the arm is already stopped by safety)."""
        if self.mode not in (SafetyMode.NORMAL, SafetyMode.REDUCED):
            return False
        self.mode = SafetyMode.PROTECTIVE_STOP
        self.stopped_at = now
        self.reason = reason
        self.protective_stops += 1
        return True

    def emergency_stop(self, reason: str) -> None:
        self.mode = SafetyMode.ROBOT_EMERGENCY_STOP
        self.robot_mode = ControllerRobotMode.POWER_OFF
        self.reason = reason

    def unlock(self, now: float, delay_s: float) -> str:
        """The dashboard's reply to "unlock protective stop"."""
        if self.mode != SafetyMode.PROTECTIVE_STOP:
            return "Protective stop releasing" if self.mode == SafetyMode.NORMAL else \
                f"Cannot unlock protective stop: safety mode is {self.mode.name}"
        if now - self.stopped_at < delay_s:
            return UNLOCK_REFUSED
        self.mode = SafetyMode.NORMAL
        self.reason = ""
        return "Protective stop releasing"

    def inject(self, fault: Fault, now: float, reason: str) -> None:
        if fault is Fault.PROTECTIVE_STOP:
            self.protective_stop(now, reason)
        elif fault is Fault.EMERGENCY_STOP:
            self.emergency_stop(reason)
        elif fault is Fault.REDUCED_MODE:
            if self.mode == SafetyMode.NORMAL:
                self.mode, self.reason = SafetyMode.REDUCED, reason
        elif fault is Fault.ENABLING_STOP:
            if self.mode in (SafetyMode.NORMAL, SafetyMode.REDUCED):
                self.mode, self.enabling_stop, self.reason = SafetyMode.SAFEGUARD_STOP, True, reason
        elif fault is Fault.REMOTE_OFF:
            self.remote_control = False
        elif fault is Fault.DROP:
            self.dropped = True
        elif fault is Fault.SILENT:
            self.silent = True

    def clear(self, fault: Fault) -> None:
        if fault is Fault.PROTECTIVE_STOP and self.mode == SafetyMode.PROTECTIVE_STOP:
            self.mode, self.reason = SafetyMode.NORMAL, ""
        elif fault is Fault.EMERGENCY_STOP and self.mode in (SafetyMode.ROBOT_EMERGENCY_STOP,
                                                              SafetyMode.SYSTEM_EMERGENCY_STOP):
            # A person released the button, powered the arm on and released the brakes.
            self.mode, self.robot_mode, self.reason = SafetyMode.NORMAL, ControllerRobotMode.RUNNING, ""
        elif fault is Fault.REDUCED_MODE and self.mode == SafetyMode.REDUCED:
            self.mode, self.reason = SafetyMode.NORMAL, ""
        elif fault is Fault.ENABLING_STOP and self.enabling_stop:
            self.enabling_stop = False
            if self.mode == SafetyMode.SAFEGUARD_STOP:
                self.mode, self.reason = SafetyMode.NORMAL, ""
        elif fault is Fault.REMOTE_OFF:
            self.remote_control = True
        elif fault is Fault.DROP:
            self.dropped = False
        elif fault is Fault.SILENT:
            self.silent = False

    def active(self) -> list[str]:
        out = []
        if self.mode == SafetyMode.PROTECTIVE_STOP:
            out.append(Fault.PROTECTIVE_STOP.value)
        if self.mode in (SafetyMode.ROBOT_EMERGENCY_STOP, SafetyMode.SYSTEM_EMERGENCY_STOP):
            out.append(Fault.EMERGENCY_STOP.value)
        if self.mode == SafetyMode.REDUCED:
            out.append(Fault.REDUCED_MODE.value)
        if self.enabling_stop:
            out.append(Fault.ENABLING_STOP.value)
        if not self.remote_control:
            out.append(Fault.REMOTE_OFF.value)
        if self.dropped:
            out.append(Fault.DROP.value)
        if self.silent:
            out.append(Fault.SILENT.value)
        return out
