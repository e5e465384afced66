"""How every command stops on a signal: the one place the CLI's signal handling lives.

``stop_signals()`` is installed by ``tso_app.cli.main`` around the command it runs: SIGTERM and
SIGHUP raise ``tso_app.errors.Interrupted`` (as Ctrl-C raises KeyboardInterrupt), so every
command's ``finally`` blocks and the App's safe stop run, and the CLI exits 143 / 129 / 130.
A signal the caller ignores stays ignored (``nohup`` keeps SIGHUP off; a background job in a
script keeps Ctrl-C off).

``hold_signals()`` wraps a stop in progress (the robot being stopped, a record flushed, worker
processes ended): Ctrl-C, SIGTERM and SIGHUP then only say "please wait", and the first one
is remembered (``.received``) so the caller can still report it (``raise_after``: raised as
Interrupted once the stop is done).

A library can turn the exception a signal raised into one of its own: numpy, interrupted in
one of its comparison callbacks, raises ``TypeError`` in the Interrupted's place. So the
handler also records the signal (``signal_received()``): the App, and ``stop_signals`` around
the command, treat any other exception that comes after a stop signal as that signal's stop,
not as a bug (a bad input and a hardware fault keep their own exits).

A hang-up (SIGHUP, or EIO read from the terminal at a prompt: ``tso_app.runtime.prompt``) leaves a
terminal that answers every read and write with EIO. ``detach_hung_up_terminal()`` points the
standard streams that were on it at /dev/null, so the stop path and the last lines never fail
on a terminal nobody reads any more.
"""

from __future__ import annotations

import os
import signal
import sys
import threading

from hardware.errors import HardwareFault
from tso_app.errors import BadInput, Interrupted

STOP_SIGNALS = tuple(s for s in (getattr(signal, "SIGINT", None), getattr(signal, "SIGTERM", None),
                                 getattr(signal, "SIGHUP", None)) if s is not None)
_SIGHUP = getattr(signal, "SIGHUP", None)

_TTY_FDS: set[int] = set()  # the standard streams that were on a terminal when the command started


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def note_terminal() -> None:
    """Remember which of stdin / stdout / stderr are on a terminal now (before any hang-up)."""
    for fd in (0, 1, 2):
        try:
            if os.isatty(fd):
                _TTY_FDS.add(fd)
        except OSError:
            pass


def detach_hung_up_terminal() -> bool:
    """Point every standard stream that was on a terminal, and no longer is one (hung up: it
    answers EIO), at /dev/null. True if any was."""
    gone = []
    for fd in sorted(_TTY_FDS):
        try:
            alive = os.isatty(fd)
        except OSError:
            alive = False
        if not alive:
            gone.append(fd)
    if not gone:
        return False
    null = os.open(os.devnull, os.O_RDWR)
    try:
        for fd in gone:
            os.dup2(null, fd)
            _TTY_FDS.discard(fd)
    finally:
        os.close(null)
    return True


_RECEIVED: list[int] = []  # the first stop signal of the command under stop_signals, if any


def signal_received() -> Interrupted | None:
    """The Interrupted for the first stop signal this command received (stop_signals), or None.
    Whatever exception follows it is that stop, whatever a library turned it into."""
    return Interrupted(_RECEIVED[0]) if _RECEIVED else None


def _raise(signum, frame) -> None:
    if not _RECEIVED:
        _RECEIVED.append(int(signum))
    if signum == _SIGHUP:
        detach_hung_up_terminal()
    raise Interrupted(signum)


class stop_signals:
    """SIGTERM and SIGHUP stop the command as Ctrl-C does (Interrupted), and every stop signal
    is recorded (``signal_received``); the previous handlers come back afterwards. Ctrl-C keeps
    a handler someone else installed. Main thread only (Python's rule); elsewhere it does
    nothing."""

    def __enter__(self):
        self.saved: dict = {}
        if not _main_thread():
            return self
        _RECEIVED.clear()
        note_terminal()
        for s in STOP_SIGNALS:
            h = signal.getsignal(s)
            if h is signal.SIG_IGN or (s == signal.SIGINT and h is not signal.default_int_handler):
                continue
            self.saved[s] = signal.signal(s, _raise)
        return self

    def __exit__(self, kind, value, tb) -> None:
        for s, h in self.saved.items():
            signal.signal(s, h)
        if not self.saved:
            return
        stop = signal_received()
        _RECEIVED.clear()
        if stop is not None and kind is not None and issubclass(kind, Exception) \
                and not issubclass(kind, (BadInput, HardwareFault)):
            raise stop from value  # the signal's stop, whatever a library made of its exception


def _say_stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


class hold_signals:
    """While a stop is in progress: Ctrl-C, SIGTERM and SIGHUP only say "please wait" (the stop
    is never cut short); ``received`` is the first such signal's number, else None. With
    ``raise_after`` (a command's cleanup), a signal held during a block that ended without an
    exception is raised afterwards (Interrupted), so the command still exits 130 / 143 / 129.
    A signal the caller ignores stays ignored. Main thread only; elsewhere it holds nothing."""

    def __init__(self, say=_say_stderr, what: str = "stopping the robot safely", raise_after: bool = False) -> None:
        self.say = say
        self.what = what
        self.raise_after = raise_after
        self.received: int | None = None
        self.saved: dict = {}

    def __enter__(self):
        if _main_thread():
            for s in STOP_SIGNALS:
                if signal.getsignal(s) is not signal.SIG_IGN:
                    self.saved[s] = signal.signal(s, self._hold)
        return self

    def _hold(self, signum, frame) -> None:
        if self.received is None:
            self.received = signum
        if signum == _SIGHUP:
            detach_hung_up_terminal()
        try:
            self.say(f"tso-app: {self.what}; please wait")
        except (OSError, ValueError):  # a terminal gone, a stream closed: the stop goes on
            pass

    def __exit__(self, kind, value, tb) -> None:
        for s, h in self.saved.items():
            signal.signal(s, h)
        if self.raise_after and kind is None and self.received is not None:
            raise Interrupted(self.received)

    def interrupted(self) -> Interrupted | None:
        """The Interrupted for the first signal held, or None."""
        return None if self.received is None else Interrupted(self.received)


def ignore_stop_signals_in_children():
    """A context manager for starting worker processes: they inherit Ctrl-C and SIGHUP ignored
    (a terminal sends those to the whole process group; the parent ends its workers itself,
    with SIGTERM), so no worker prints a traceback of its own."""
    return _Ignoring()


class _Ignoring:
    def __enter__(self):
        self.saved: dict = {}
        self.mask = None
        if _main_thread():
            sigs = {s for s in (signal.SIGINT, _SIGHUP) if s is not None}
            # Blocked first: one that comes meanwhile waits, and reaches this process afterwards.
            self.mask = signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
            for s in sigs:
                self.saved[s] = signal.signal(s, signal.SIG_IGN)
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self.saved.items():
            signal.signal(s, h)
        if self.mask is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, self.mask)
