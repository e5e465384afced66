"""The host's side of the RTDE watchdog: the UR5e driver arms it at connect (``setWatchdog``,
``[robot] watchdog_hz``), and the controller stops ur-rtde's control script when nothing has
come from the host for one watchdog period.

``WatchdogFeeder`` keeps the book of what the driver sent (every servo cycle, every kick) and
runs the kicker: a thread that calls the driver's kick every half period, only while the app's
main loop has checked in within ``hardware.liveness.FRESH_S`` and the driver is not streaming
(the servo packages feed the watchdog then). A main loop that is frozen, hung or stuck stops
the kicks; a frozen process stops everything. Either way the feeder knows afterwards that the
feeding lapsed for longer than one period while it last knew the script running: when the
driver then reads its script stopped, it was the watchdog. The kicker reads the script's state
after each kick, the driver after each servo cycle and whenever it reads the controller.
"""

from __future__ import annotations

import threading
import time
from typing import Callable, NamedTuple

from hardware import liveness


# A reading of the script "running" this soon after a lapse in the feeding ended may be stale:
# the controller stopped the script during the lapse, and the data package that says so had
# not come yet (a busy host's receive thread). Only a "running" read later than this forgives
# the lapse.
STALE_READING_S = 0.5


class WatchdogStop(NamedTuple):
    """The RTDE watchdog stopped the control script between motions (the driver restarted it)."""

    feed_gap_s: float  # the longest time the driver sent the controller nothing
    period_s: float  # the watchdog's period
    message: str


class WatchdogFeeder:
    def __init__(self, hz: float, kick: Callable[[], bool], running: Callable[[], bool], may_kick: Callable[[], bool],
                 name: str = "ur5e"):
        self.hz = float(hz)
        self.period_s = 1.0 / self.hz
        self._kick = kick  # sends one kick; True if it went out
        self._running = running  # reads whether the control script runs
        self._may_kick = may_kick  # False while the driver streams or has no control interface
        self._name = name
        self._lock = threading.Lock()
        self._armed = False
        self._fed_at = time.monotonic()
        self._gap = 0.0  # the longest the driver sent nothing since it last read the script running
        self._run_seen = False
        self._lapse = 0.0  # the last lapse longer than a period, kept until a late "running" read
        self._lapse_end = 0.0  # when the feeding resumed after it
        self.fired_gap_s: float | None = None  # the gap after which the script was read stopped
        self.kicks = 0
        self._stop: threading.Event | None = None
        self._thread: threading.Thread | None = None

    # ---- the book ----------------------------------------------------------------------------
    # The watchdog stopped the script when the driver reads it stopped after it last read it
    # running, and between the two it sent nothing for longer than one period. A script read
    # stopped with no such gap stopped for another reason (a protective or emergency stop, Stop
    # on the pendant), and stays so until the watchdog is armed again.
    def armed(self) -> None:
        """The watchdog was (re)armed on a script just started (and read running)."""
        with self._lock:
            self._armed = True
            self._fed_at = time.monotonic()
            self._gap = 0.0
            self._lapse = 0.0
            self._run_seen = True
            self.fired_gap_s: float | None = None

    def disarmed(self) -> None:
        with self._lock:
            self._armed = False

    def fed(self) -> None:
        """Something went to the controller now (a servo package, a kick)."""
        now = time.monotonic()
        with self._lock:
            silent = now - self._fed_at
            self._gap = max(self._gap, silent)
            if silent > self.period_s:
                self._lapse, self._lapse_end = max(self._lapse, silent), now
            self._fed_at = now

    def seen(self, running: bool) -> None:
        """A reading of the controller: the control script runs or not."""
        now = time.monotonic()
        with self._lock:
            if not self._armed:
                return
            if running:
                self._gap = 0.0
                if self._lapse and now - self._lapse_end > STALE_READING_S:
                    self._lapse = 0.0  # read running well after the lapse: the watchdog forgave it
            elif self._run_seen and self.fired_gap_s is None:
                gap = max(self._gap, now - self._fed_at, self._lapse)
                if gap > self.period_s:
                    self.fired_gap_s = gap
            self._run_seen = running

    def gap_s(self) -> float:
        """The longest the driver sent nothing since it last read the script running (up to now;
        kept after the link is lost, for the fault's account)."""
        with self._lock:
            return max(self._gap, time.monotonic() - self._fed_at)

    @property
    def lapse_pending(self) -> bool:
        """The feeding lapses now, or lapsed for longer than a period and no "running" read since
        has been late enough to forgive it: a "running" read now may be stale (the script
        stopped meanwhile)."""
        with self._lock:
            silent = time.monotonic() - self._fed_at > self.period_s
            return self._armed and self.fired_gap_s is None and (self._lapse > 0.0 or silent)

    @property
    def fired(self) -> bool:
        """The watchdog stopped the script since it was armed."""
        return self.fired_gap_s is not None

    # ---- the kicker -----------------------------------------------------------------------------
    def start(self) -> None:
        if self._stop is not None:
            return
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(self._stop,), daemon=True,
                                        name=f"{self._name}-watchdog-kicker")
        self._thread.start()

    def stop(self, wait_s: float = 0.0) -> None:
        """No more kicks; wait up to ``wait_s`` for one under way to end."""
        if self._stop is not None:
            self._stop.set()
            self._stop = None
            if wait_s > 0 and self._thread is not threading.current_thread():
                self._thread.join(wait_s)

    def _run(self, stop: threading.Event) -> None:
        interval = self.period_s / 2.0
        while not stop.wait(interval):
            if not liveness.fresh() or not self._may_kick():
                continue
            try:
                ok = self._kick()
                if ok is True:
                    self.kicks += 1
                    self.fed()
                self.seen(self._running() is True)
            except Exception:  # noqa: BLE001 - a lost link: the driver's own calls say so
                continue
