"""Errors the CLI turns into exit codes.

``BadInput`` (exit 2) is for anything a person gave us that we refuse: usage, a config file,
a calibration file, a policy bundle. Its text is ONE line that names the file, the field and
what is allowed, so it can be printed without a traceback and acted on directly::

    config.toml: [safety] table_clearance = -1: must be >= 0

Hardware faults are ``hardware.HardwareFault`` (exit 3); anything else is an internal error
(exit 1, with traceback).
"""

from __future__ import annotations

from pathlib import Path

import signal

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_BAD_INPUT = 2
EXIT_HARDWARE = 3
EXIT_ATTENTION = 4  # stopped for a person to look (target lost, plan refused, a failed check step)


class RunStopped(Exception):
    """A clean end of a run that was asked for, not a failure: a person's q or Ctrl-D at a
    prompt, the end of a recording being replayed. The App stops safely and exits 0."""


class OperatorStopped(RunStopped):
    """The person at the table (or at a prompt) chose to stop: q, Ctrl-D (end of input), or a
    terminal gone (EIO) at a prompt (tso_app.runtime.prompt)."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C, SIGTERM or SIGHUP: stop safely, then exit 128 + the signal's number (130, 143,
    129). A plain KeyboardInterrupt counts as Ctrl-C."""

    def __init__(self, signum: int = signal.SIGINT) -> None:
        self.signum = int(signum)
        super().__init__(self.name)

    @property
    def name(self) -> str:
        return {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM"}.get(self.signum, signal.Signals(self.signum).name)

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    @classmethod
    def of(cls, e: KeyboardInterrupt) -> "Interrupted":
        return e if isinstance(e, cls) else cls(signal.SIGINT)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


class BadInput(Exception):
    """Input we refuse; ``str()`` is one line: ``FILE: FIELD = VALUE: PROBLEM``.

    ``file`` and ``field`` are optional so that usage errors (no file) fit too; ``value`` is
    shown only when given. The parts are kept as attributes for tests and run records.
    """

    exit_code = EXIT_BAD_INPUT

    def __init__(
        self,
        problem: str,
        *,
        file: str | Path | None = None,
        field: str | None = None,
        value: str | None = None,
    ) -> None:
        self.problem = _one_line(problem)
        self.file = None if file is None else str(file)
        self.field = field
        self.value = value
        super().__init__(self._format())

    def _format(self) -> str:
        where = self.field or ""
        if where and self.value is not None:
            where = f"{where} = {_one_line(self.value)}"
        parts = [p for p in (self.file, where) if p]
        return ": ".join(parts + [self.problem])

    def __str__(self) -> str:
        return self._format()
