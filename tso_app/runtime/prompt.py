"""Asking the person at the cell: the one place every prompt reads its answer.

The person's stop is ``OperatorStopped`` (tso_app.errors; a clean safe stop), whichever way
it comes: a stop answer (``q``), Ctrl-D or a closed stdin (EOFError), or a terminal gone (an
OSError EIO: the terminal hung up, an ssh connection dropped, a pty's other end closed). The
last two also point a hung-up terminal's streams at /dev/null (tso_app.runtime.stopping), so the stop
path can still print. Ctrl-C, SIGTERM and SIGHUP (KeyboardInterrupt, tso_app.errors.Interrupted)
pass through unchanged: they end with their own exit codes (130 / 143 / 129).

A prompt is part of the main loop: while it waits for the answer it checks in
(hardware.liveness) every ``WAIT_S``, so a driver keeps its controller's watchdog fed while the
person decides, and stops feeding it when the process freezes.
"""

from __future__ import annotations

import errno
import os
import select
import sys
from typing import Callable, TextIO

from hardware.liveness import check_in
from tso_app.errors import OperatorStopped

Reader = Callable[[str], str]  # prompt -> the line typed (input's signature)

# How often a prompt waiting for its answer checks in: well inside hardware.liveness.FRESH_S.
WAIT_S = 0.2


def read_line(stream: TextIO) -> str:
    """``stream.readline()``, checking in every WAIT_S while no input is there ("" at the end
    of input). A stream with a file descriptor is read from the descriptor a byte at a time,
    past Python's buffer, so that no typed-ahead line waits in a buffer that select() cannot
    see; one without (a StringIO) is read at once."""
    try:
        fd = stream.fileno()
    except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation is both
        check_in()
        return stream.readline()
    got = bytearray()
    while not got.endswith(b"\n"):
        check_in()
        if not select.select([fd], [], [], WAIT_S)[0]:
            continue
        byte = os.read(fd, 1)  # EIO here: the terminal is gone (ask says so)
        if not byte:
            break
        got += byte
    check_in()
    return got.decode(getattr(stream, "encoding", None) or "utf-8", errors="replace")


def _input(prompt: str, out: TextIO) -> str:
    print(prompt, end="", file=out, flush=True)
    line = read_line(sys.stdin)
    if not line:
        raise EOFError
    return line


def _on_terminal(stream: TextIO) -> bool:
    try:
        return os.isatty(stream.fileno())
    except (AttributeError, OSError, ValueError):
        return False


def stdin_input(prompt: str) -> str:
    """input(), checking in while it waits (read_line): the default reader of every prompt. The
    prompt goes where input() puts it: on stderr when stdin and stdout are a terminal, else on
    stdout."""
    return _input(prompt, sys.stderr if _on_terminal(sys.stdin) and _on_terminal(sys.stdout) else sys.stdout)


def stderr_input(prompt: str) -> str:
    """stdin_input, with the prompt on stderr (where stdout is kept for --json)."""
    return _input(prompt, sys.stderr)


def ask(question: str, where: str, read: Reader | None = None, *, stop: tuple[str, ...] = ("q",)) -> str:
    """The person's answer to ``question`` (stripped, lower case), read by ``read`` (default
    stdin_input). Raises OperatorStopped naming ``where`` for an answer in ``stop``, the end of input
    or a terminal gone."""
    from tso_app.runtime.stopping import detach_hung_up_terminal

    read = stdin_input if read is None else read
    try:
        answer = read(question)
    except EOFError:
        detach_hung_up_terminal()  # a terminal that hung up reads as the end of input too
        raise OperatorStopped(f"stopped at {where} (end of input)") from None
    except OSError as e:
        if e.errno != errno.EIO:
            raise
        detach_hung_up_terminal()
        raise OperatorStopped(f"stopped at {where} (the terminal is gone: {e.strerror or 'EIO'})") from None
    answer = answer.strip().lower()
    if answer in stop:
        raise OperatorStopped(f"stopped at {where}")
    return answer


def go(question: str, where: str, read: Reader | None = None) -> None:
    """Returns on Enter (or y); anything else stops (OperatorStopped): before a motion."""
    if ask(question, where, read) not in ("", "y", "yes"):
        raise OperatorStopped(f"stopped at {where}")


def yes(question: str, where: str, read: Reader | None = None) -> bool:
    """A [y/N] question: True for y; the end of input or a terminal gone stop (OperatorStopped)."""
    return ask(question, where, read, stop=()) in ("y", "yes")
