"""Terminal output a person likes: a progress bar and the final Table-I style table."""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, total: int, label: str = "episodes", stream=None, enabled: bool = True):
        self.total = total
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.done = 0
        self.wins = 0
        self.t0 = time.perf_counter()
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last_pct = -1

    def update(self, success: bool) -> None:
        self.done += 1
        self.wins += int(success)
        if not self.enabled:
            return
        pct = int(100 * self.done / self.total)
        if not self.tty and pct // 10 == self._last_pct // 10 and self.done != self.total:
            return
        self._last_pct = pct
        width = 30
        fill = int(width * self.done / self.total)
        el = time.perf_counter() - self.t0
        eta = el / self.done * (self.total - self.done)
        line = (f"[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} {self.label}  "
                f"success {100 * self.wins / self.done:5.1f}%  {el:6.0f} s elapsed, ~{eta:4.0f} s left")
        end = "\r" if self.tty and self.done != self.total else "\n"
        print(line, end=end, file=self.stream, flush=True)


def table(rows: list[dict], stream=None) -> None:
    """rows: {policy, env, episodes, success_rate, mean_actions, std_actions, outcomes}."""
    stream = stream or sys.stdout
    head = f"{'policy':<28s} {'env':<5s} {'episodes':>8s} {'success %':>9s} {'mean act':>8s} {'std':>5s}  failures"
    print(head, file=stream)
    print("-" * len(head), file=stream)
    for r in rows:
        fails = ", ".join(f"{k} {v}" for k, v in r["outcomes"].items() if v and k != "singulated") or "none"
        ma = "-" if r["mean_actions"] is None else f"{r['mean_actions']:.2f}"
        sa = "-" if r["std_actions"] is None else f"{r['std_actions']:.2f}"
        print(f"{r['policy'][:28]:<28s} {r['env']:<5s} {r['episodes']:>8d} {100 * r['success_rate']:>9.1f} {ma:>8s} {sa:>5s}  {fails}",
              file=stream)


class ClosedPipeSafe:
    """Standard output that survives its reader going away (``tso-app run ... | head -1``): the
    first BrokenPipeError points the file descriptor at /dev/null, says so once on stderr, and
    the command goes on (a run's record is still written, the robot still stops safely), with
    no traceback now or at exit."""

    def __init__(self, stream) -> None:
        self._stream = stream
        self.closed_pipe = False

    def _lost(self) -> None:
        if not self.closed_pipe:
            self.closed_pipe = True
            import os

            try:
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, self._stream.fileno())
                os.close(devnull)
            except (OSError, ValueError, AttributeError):
                pass
            print("tso-app: standard output was closed (its reader ended); going on without it", file=sys.stderr,
                  flush=True)

    def write(self, text: str) -> int:
        if self.closed_pipe:
            return len(text)
        try:
            return self._stream.write(text)
        except BrokenPipeError:
            self._lost()
            return len(text)

    def flush(self) -> None:
        if self.closed_pipe:
            return
        try:
            self._stream.flush()
        except BrokenPipeError:
            self._lost()

    def __getattr__(self, name):
        return getattr(self._stream, name)
