"""Fault drills through the UR controller emulator (``run --fake --rtde --fault ...``).

The twin robot injects its drills itself; over ur-rtde the fault has to come from the
controller, as a real one would: a watcher injects it through the emulator's side channel
once the arm is moving, half-way into the drill's motion, and the real UR5e driver must see
it and stop.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

# Robot fault drill -> what the emulator raises.
_EMULATOR_FAULTS = {"protective_stop_after": "protective_stop", "disconnect_after": "drop"}
_MOVED_RAD = math.radians(1.5)  # "moving": a joint this far from where the motion began


class EmulatorDrill:
    """Arms one drill ({"protective_stop_after": n} or {"disconnect_after": n}: during the
    (n+1)-th motion) on an emulator; ``wrap(robot)`` returns the robot that triggers it."""

    def __init__(self, emulator, faults: dict):
        unknown = set(faults) - set(_EMULATOR_FAULTS)
        if unknown:
            raise ValueError(f"no emulator drill for {sorted(unknown)}; choose from {sorted(_EMULATOR_FAULTS)}")
        self.emulator = emulator
        self.faults = dict(faults)
        self.executions = 0
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()

    def wrap(self, robot):
        drill = self

        class _Drilled:
            def __getattr__(self, name):
                return getattr(robot, name)

            def execute(self, trajectory):
                drill._arm(np.asarray(robot.joint_positions(), float))
                return robot.execute(trajectory)

        return _Drilled()

    def _arm(self, q0: np.ndarray) -> None:
        k = self.executions
        self.executions += 1
        for kind, n in self.faults.items():
            if k == n:
                t = threading.Thread(target=self._watch, args=(_EMULATOR_FAULTS[kind], q0), daemon=True)
                t.start()
                self._threads.append(t)

    def _watch(self, fault: str, q0: np.ndarray) -> None:
        from hardware.sim.ur_controller import SideChannel

        side = SideChannel(self.emulator.host, self.emulator.settings.ports.side)  # a connection of its own
        deadline = time.monotonic() + 30.0
        try:
            while not self._stop.is_set() and time.monotonic() < deadline:
                q = np.asarray(side.state()["joints"], float)
                if np.max(np.abs(q - q0)) > _MOVED_RAD:
                    side.inject(fault, "fault drill")
                    return
                time.sleep(0.01)
        except Exception:  # noqa: BLE001 - the emulator went away: nothing left to drill
            pass
        finally:
            side.close()

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
