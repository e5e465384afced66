"""Library calls with deadlines: ur-rtde blocks in C++ and reports trouble by printing, by
returning False or by returning stale values, so the driver never waits on it unbounded.

Every call runs on one worker thread (ur-rtde's methods release the GIL while they block) and
the caller waits at most the call's deadline. A call that overruns leaves the worker stuck in
the library: the caller is then "wedged" and refuses further calls at once, and the driver
treats the controller as lost. Library objects the driver is done with are kept alive for
good (``keep_forever``): their C++ destructors call disconnect again, which sleeps 0.5 s
holding the GIL and joins threads that may never end (a hang at interpreter exit).

ur-rtde's constructors are the exception: they hold the GIL, so nothing in the process runs
until they return and no deadline can cut them short. The driver probes the controller with
its own sockets just before each constructor (``hardware.ur5e.probe``) instead.
"""

from __future__ import annotations

import atexit
import ctypes
import queue
import threading
import time
from typing import Any, Callable

# At exit, wait this long (in all) for workers still inside a ur-rtde call. A call that
# returns while the interpreter is finalizing kills the process (pybind11 re-takes the GIL
# in a noexcept destructor and the thread is terminated there: std::terminate).
EXIT_WAIT_S = 5.0
_stuck: list[threading.Thread] = []


class CallTimedOut(Exception):
    """A library call did not return within its deadline (or an earlier one never did)."""


class DeadlineCaller:
    def __init__(self, name: str = "ur-rtde"):
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self.wedged: str | None = None  # the call that never returned
        self._thread = threading.Thread(target=self._work, daemon=True, name=f"{name}-calls")
        self._thread.start()

    def _work(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            fn, args, box, done = job
            try:
                box.append((True, fn(*args)))
            except BaseException as e:  # noqa: BLE001 - handed to the caller, who decides
                box.append((False, e))
            done.set()

    def call(self, fn: Callable[..., Any], *args: Any, timeout: float, what: str) -> Any:
        """fn(*args) on the worker; its result, or its exception re-raised; CallTimedOut after
        ``timeout`` seconds."""
        if self.wedged is not None:
            raise CallTimedOut(f"{what}: not sent, an earlier call ({self.wedged}) never returned")
        box: list = []
        done = threading.Event()
        self._jobs.put((fn, args, box, done))
        if not done.wait(timeout):
            self.wedged = what
            _stuck.append(self._thread)
            raise CallTimedOut(f"{what} did not return within {timeout:.1f} s")
        ok, value = box[0]
        if ok:
            return value
        raise value

    def close(self) -> None:
        """Let the worker end (after the job it is on, if it is stuck in one)."""
        self._jobs.put(None)


def track_stuck(thread: threading.Thread) -> None:
    """A thread that may still be inside ur-rtde: waited for at exit (EXIT_WAIT_S in all)."""
    _stuck.append(thread)


@atexit.register
def _wait_for_stuck_calls() -> None:
    deadline = time.monotonic() + EXIT_WAIT_S
    for t in _stuck:
        t.join(max(deadline - time.monotonic(), 0.0))


def keep_forever(*objects: Any) -> None:
    """Never free these (one extra reference each, never released)."""
    for obj in objects:
        if obj is not None:
            ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))
