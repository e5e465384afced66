"""URScript's ``rtde_set_watchdog(variable, min_frequency, action)``, as the controller carries
it out: once armed, every RTDE input package that sets ``variable`` is an update; no update
within ``1 / min_frequency`` and the action is taken ("stop": the program stops, the arm
decelerates to rest; "ignore": nothing; "pause" is not emulated: arming it is a script error). A ``min_frequency`` of 0 removes that variable's
watchdog; arming one again replaces it. Every watchdog ends with the program.

ur-rtde's control script arms one at command 35 (``setWatchdog``): on
``input_int_register_0``, its command register, with the action "stop"; every package the
client sends writes that register (servoJ's every cycle, ``kickWatchdog``'s a 0).

Each control cycle counts the wall time since the cycle before, but never more than one
control period: the time in which a package could have come in. A loop that stalled (a loaded
host, a stopped process) and then runs its missed cycles back to back to catch up counts those
cycles for the little wall time they take, so a busy machine does not trip it; a loop that keeps
time counts exactly one period per cycle (controller time).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

ACTIONS = ("ignore", "stop")


@dataclass
class _Armed:
    min_frequency: float
    action: str
    silent_s: float = 0.0  # counted since the last update


class RtdeWatchdogs:
    """The watchdogs of the running program, by variable name."""

    def __init__(self, period_s: float):
        self.period_s = period_s
        self._armed: dict[str, _Armed] = {}
        self.stops = 0  # programs stopped by a watchdog, since the emulator started
        self.last_stop: dict | None = None  # the last one: variable, min_frequency, silent_s
        self.uncounted_s = 0.0  # controller time not counted (the loop was catching up)

    def arm(self, variable: str, min_frequency: float, action: str) -> None:
        if action not in ACTIONS:
            raise ValueError(f"rtde_set_watchdog: action {action!r}, not one of {', '.join(ACTIONS)}")
        if not (math.isfinite(min_frequency) and min_frequency > 0):
            self._armed.pop(variable, None)
            return
        self._armed[variable] = _Armed(float(min_frequency), action)

    def clear(self) -> None:
        self._armed.clear()

    def reset_stats(self) -> None:
        self.stops, self.last_stop, self.uncounted_s = 0, None, 0.0

    def updated(self, names) -> None:
        """An input package set these variables."""
        for name in names:
            w = self._armed.get(name)
            if w is not None:
                w.silent_s = 0.0

    def tick(self, wall_s: float) -> str | None:
        """One control cycle, ``wall_s`` after the one before: the reason to stop the program
        now, or None."""
        if not self._armed:
            return None
        counted = min(max(wall_s, 0.0), self.period_s)
        self.uncounted_s += self.period_s - counted
        for name, w in self._armed.items():
            w.silent_s += counted
            if w.silent_s > 1.0 / w.min_frequency + 1e-9 and w.action != "ignore":
                silent_s = w.silent_s
                self.stops += 1
                self.last_stop = {"variable": name, "min_frequency": w.min_frequency, "silent_s": silent_s,
                                  "action": w.action}
                return (f"RTDE watchdog: no update of {name} for {silent_s * 1000:.0f} ms (min frequency "
                        f"{w.min_frequency:g} Hz): the program stopped")
        return None

    def state(self) -> dict:
        return {"armed": {n: {"min_frequency": w.min_frequency, "action": w.action,
                              "silent_s": w.silent_s} for n, w in self._armed.items()},
                "stops": self.stops, "last_stop": self.last_stop, "uncounted_s": self.uncounted_s}
