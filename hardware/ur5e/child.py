"""The ur-rtde process: ``python -m hardware.ur5e.child FD``, started by ``hardware.ur5e.link``.

It owns every ur-rtde object of one connection and serves the driver's calls over the
connection on file descriptor FD, one at a time, on its one thread. A request is
``(target, name, args)``: target ``"calls"`` runs ``hardware.ur5e.calls.<name>(objects, *args)``;
``"dash"``, ``"recv"``, ``"ctrl"`` call that method of that object. The reply is ``(True, value)``
or ``(False, exception)``. ``("exit", "", ())`` ends it. It ignores Ctrl-C (the driver, in the
parent, does the safe stop) and ends when the parent is gone. It leaves with ``os._exit``: ur-rtde's
destructors would disconnect again and may wait on threads that never end.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from multiprocessing.connection import Connection

PARENT_POLL_S = 0.5


class RemoteError(RuntimeError):
    """An exception from the child that could not be sent as itself."""


def _watch_parent(parent: int) -> None:
    while True:
        time.sleep(PARENT_POLL_S)
        if os.getppid() != parent:
            os._exit(1)


def _dispatch(objs, request):
    from hardware.ur5e import calls

    target, name, args = request
    if target == "calls":
        return getattr(calls, name)(objs, *args)
    obj = getattr(objs, target)
    if obj is None:
        raise RuntimeError(f"no {target} object (not created yet)")
    return getattr(obj, name)(*args)


def _reply(conn: Connection, ok: bool, value) -> bool:
    """Send one answer; False if the parent is gone."""
    try:
        try:
            conn.send((ok, value))
        except OSError:
            raise
        except Exception as e:  # noqa: BLE001 - an exception (or value) that does not pickle
            conn.send((False, RemoteError(f"{type(value).__name__}: {value} (not sendable: {e})")))
    except OSError:
        return False
    return True


def serve(conn: Connection, lib) -> None:
    """Answer requests until told to exit or the connection closes."""
    from hardware.ur5e.calls import Objects

    objs = Objects(lib)
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            return
        if request[0] == "exit":
            _reply(conn, True, None)
            return
        try:
            ok, value = True, _dispatch(objs, request)
        except Exception as e:  # noqa: BLE001 - the driver decides what a library error means
            ok, value = False, e
        if not _reply(conn, ok, value):
            return


def main(argv: list[str]) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    conn = Connection(int(argv[0]))
    threading.Thread(target=_watch_parent, args=(os.getppid(),), daemon=True, name="parent-watch").start()
    from hardware.errors import DriverUnavailable
    from hardware.ur5e.library import load_ur_rtde

    try:
        lib = load_ur_rtde()
    except DriverUnavailable as e:
        _reply(conn, False, e)
        os._exit(0)
    _reply(conn, True, os.getpid())  # ready
    serve(conn, lib)
    sys.stdout.flush()
    os._exit(0)


if __name__ == "__main__":
    main(sys.argv[1:])
