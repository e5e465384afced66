"""The main loop's check-in: how a driver tells that the process driving it is still alive.

The app's main loop calls ``check_in()`` wherever it makes progress: every state, every servo
cycle, while it decides, and every fraction of a second while it waits at a prompt. A driver
whose controller needs to hear from the host (the UR5e's RTDE watchdog) keeps the controller
fed only while ``since_check_in()`` is under ``FRESH_S``: a main loop that is frozen (SIGSTOP),
hung, or stuck in a long computation stops the feeding, and the controller stops on its own.

The stamp is ``time.monotonic()`` (one clock for every thread and process of the machine).
"""

from __future__ import annotations

import time

# The main loop must have checked in within this long for a driver to keep its controller fed.
FRESH_S = 1.0

_last = time.monotonic()


def check_in() -> None:
    """The main loop is alive now."""
    global _last
    _last = time.monotonic()


def last_check_in() -> float:
    """When the main loop last checked in (time.monotonic())."""
    return _last


def since_check_in() -> float:
    """Seconds since the main loop last checked in."""
    return time.monotonic() - _last


def fresh() -> bool:
    """The main loop checked in within FRESH_S."""
    return since_check_in() < FRESH_S
