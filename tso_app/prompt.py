"""Asking the person at the cell: the one place every prompt reads its answer.

The person's stop is ``OperatorStopped`` (tso_app.errors; a clean safe stop), whichever way
it comes: a stop answer (``q``), Ctrl-D or a closed stdin (EOFError), or a terminal gone (an
OSError EIO: the terminal hung up, an ssh connection dropped, a pty's other end closed). The
last two also point a hung-up terminal's streams at /dev/null (tso_app.stopping), so the stop
path can still print. Ctrl-C, SIGTERM and SIGHUP (KeyboardInterrupt, tso_app.errors.Interrupted)
pass through unchanged: they end with their own exit codes (130 / 143 / 129).
"""

from __future__ import annotations

import errno
import sys
from typing import Callable

from tso_app.errors import OperatorStopped

Reader = Callable[[str], str]  # prompt -> the line typed (input's signature)


def stderr_input(prompt: str) -> str:
    """input(), with the prompt on stderr (where stdout is kept for --json)."""
    print(prompt, end="", file=sys.stderr, flush=True)
    line = sys.stdin.readline()
    if not line:
        raise EOFError
    return line


def ask(question: str, where: str, read: Reader | None = None, *, stop: tuple[str, ...] = ("q",)) -> str:
    """The person's answer to ``question`` (stripped, lower case), read by ``read`` (default
    input). Raises OperatorStopped naming ``where`` for an answer in ``stop``, the end of input
    or a terminal gone."""
    from tso_app.stopping import detach_hung_up_terminal

    read = input if read is None else read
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
