"""The driver's side of the ur-rtde process (``hardware.ur5e.child``): every ur-rtde call, with
its deadline, over a socket pair.

ur-rtde crashed the app's own process (SIGSEGV in its reconnect, after a 3 s freeze of the
controller), so its objects live in a process of their own, started fresh (``python -m``, not a
fork of this process with its MuJoCo, torch and GL threads). ``Link.remote(name)`` is a proxy
whose attributes are handles of that object's methods in the child; ``Link.call(handle, *args,
timeout=, what=)`` sends one call and waits at most ``timeout`` for its answer. Calls from two
threads are serialised here; the child runs one at a time.

A call that overruns its deadline kills the child (SIGKILL) and raises CallTimedOut; a child
that died (a crash, an exit, killed) raises LinkLost naming how. Either way the child is reaped,
so no ur-rtde object of a lost connection lives on to reconnect, or to send stopScript to the
next session's script once the controller's ports reopen. ``close`` ends it cleanly within a
bound (disconnects, exit), then kills.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

# A fresh interpreter importing numpy and ur-rtde; a loaded host takes seconds.
CHILD_START_TIMEOUT_S = 20.0
REAP_TIMEOUT_S = 2.0
# The package root, so the child imports this checkout's hardware package.
_ROOT = Path(__file__).resolve().parents[2]


class LinkLost(Exception):
    """The ur-rtde process is gone: it died, was killed, or an earlier call overran."""


class CallTimedOut(LinkLost):
    """A call did not return within its deadline (the child is killed for it)."""


class RemoteMethod:
    """``target.name`` in the child, as ``Link.call`` takes it; ``__name__`` is the method's name
    (what a call names when it is given no ``what``)."""

    __slots__ = ("link", "target", "name", "__name__")

    def __init__(self, link: "Link", target: str, name: str):
        self.link, self.target, self.name, self.__name__ = link, target, name, name


class RemoteObject:
    """An object in the child: ``obj.method`` is a RemoteMethod for ``Link.call``."""

    def __init__(self, link: "Link", target: str):
        self._link, self._target = link, target

    def __getattr__(self, name: str) -> RemoteMethod:
        if name.startswith("_"):
            raise AttributeError(name)
        return RemoteMethod(self._link, self._target, name)


def _how_it_ended(code: int | None) -> str:
    if code is None:
        return "it is still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


class Link:
    def __init__(self, conn: Connection, process):
        self._conn = conn
        self.process = process  # subprocess.Popen, or a stand-in with pid, kill, wait, poll
        self._lock = threading.Lock()
        self.lost: str | None = None  # why the link is gone

    @property
    def pid(self) -> int | None:
        return self.process.pid

    @property
    def alive(self) -> bool:
        return self.lost is None

    def remote(self, target: str) -> RemoteObject:
        return RemoteObject(self, target)

    def call(self, fn: RemoteMethod, *args: Any, timeout: float, what: str) -> Any:
        """fn(*args) in the child: its result, or its exception re-raised; CallTimedOut after
        ``timeout`` seconds (the child killed), LinkLost if the child is gone."""
        if not isinstance(fn, RemoteMethod) or fn.link is not self:
            raise TypeError(f"{what}: not a method of this link's objects: {fn!r}")
        with self._lock:
            if self.lost is not None:
                raise LinkLost(f"{what}: not sent, the ur-rtde process is gone ({self.lost})")
            try:
                self._conn.send((fn.target, fn.name, args))
                if not self._conn.poll(timeout):
                    self._kill(f"{what} did not return within {timeout:.1f} s")
                    raise CallTimedOut(f"{what} did not return within {timeout:.1f} s")
                ok, value = self._conn.recv()
            except (EOFError, OSError):
                raise LinkLost(self._died(what)) from None
        if ok:
            return value
        raise value

    def _died(self, what: str) -> str:
        try:
            code = self.process.wait(REAP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            code = None
        why = f"the ur-rtde process died during {what} ({_how_it_ended(code)})"
        self._kill(why)
        return why

    def _kill(self, why: str) -> None:
        if self.lost is None:
            self.lost = why
        if self.process.poll() is None:
            try:
                self.process.kill()
            except OSError:
                pass
        try:
            self.process.wait(REAP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            pass
        self._conn.close()

    def kill(self, why: str) -> None:
        """SIGKILL the child and reap it (at once, whatever it is doing)."""
        if self._lock.acquire(timeout=0.0):
            try:
                self._kill(why)
            finally:
                self._lock.release()
        else:  # a call is waiting on the child: killing it ends that wait too
            if self.process.poll() is None:
                try:
                    self.process.kill()
                except OSError:
                    pass

    def close(self, timeout: float) -> None:
        """Disconnect every ur-rtde object and let the child exit, all within ``timeout``; kill it
        after that (or if a call is still waiting on it)."""
        deadline = time.monotonic() + timeout
        if not self._lock.acquire(timeout=timeout):
            self.kill("closed while a call was still waiting")
            return
        try:
            if self.lost is None:
                try:
                    for request in (("calls", "close_all", ()), ("exit", "", ())):
                        self._conn.send(request)
                        if not self._conn.poll(max(deadline - time.monotonic(), 0.0)):
                            break
                        self._conn.recv()
                    self.process.wait(max(deadline - time.monotonic(), 0.01))
                except (EOFError, OSError, subprocess.TimeoutExpired):
                    pass
            self._kill(self.lost or "closed")
        finally:
            self._lock.release()


def start_link(name: str = "ur-rtde") -> Link:
    """Start the ur-rtde process; the link once it has loaded ur-rtde. Raises the child's
    DriverUnavailable if ur-rtde cannot be imported, LinkLost if it does not start."""
    ours, theirs = socket.socketpair()
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(_ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    try:
        process = subprocess.Popen([sys.executable, "-m", "hardware.ur5e.child", str(theirs.fileno())],
                                   pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL, env=env, cwd=str(_ROOT))
    except OSError as e:
        ours.close()
        raise LinkLost(f"could not start the ur-rtde process ({name}): {e}") from None
    finally:
        theirs.close()
    return _handshake(Link(Connection(ours.detach()), process), f"the ur-rtde process ({name})")


def _handshake(link: Link, what: str) -> Link:
    try:
        if not link._conn.poll(CHILD_START_TIMEOUT_S):
            link.kill(f"{what} did not start")
            raise LinkLost(f"{what} did not start within {CHILD_START_TIMEOUT_S:.0f} s")
        ok, value = link._conn.recv()
    except (EOFError, OSError):
        raise LinkLost(link._died("its start")) from None
    if not ok:
        link.kill("could not load ur-rtde")
        raise value
    return link


class _ThreadPeer:
    """A child served on a thread of this process (tests with fake libraries only): killing it
    only cuts the connection; the thread ends when its call returns."""

    pid = None

    def __init__(self, thread: threading.Thread):
        self.thread = thread
        self._killed = False

    def poll(self):
        return -signal.SIGKILL if self._killed else (None if self.thread.is_alive() else 0)

    def kill(self):
        self._killed = True

    def wait(self, timeout=None):
        return self.poll()


def start_link_in_thread(lib) -> Link:
    """A link to ``serve`` on a thread of this process, over ``lib`` (a ``library.UrRtde`` of
    fakes). The protocol is the child's; nothing is isolated."""
    from hardware.ur5e.child import serve

    ours, theirs = socket.socketpair()
    conn_theirs = Connection(theirs.detach())

    def run():
        conn_theirs.send((True, None))
        serve(conn_theirs, lib)
        conn_theirs.close()

    thread = threading.Thread(target=run, daemon=True, name="ur-rtde-fake-child")
    thread.start()
    return _handshake(Link(Connection(ours.detach()), _ThreadPeer(thread)), "the fake ur-rtde thread")
