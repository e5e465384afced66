"""Start the UR controller emulator in its own process and wait until it serves.

    with start_emulator(settings) as emu:      # ports 30004, 29999, 30003 and the side port
        emu.side.load_scene(scene)
        robot = UR5eRobot(...host="127.0.0.1"...)

Its own process because the ur-rtde client blocks in C++ (its constructors even hold the
GIL), and because the controller must keep its 2 ms cycle whatever the client does. The
ports are fixed by ur-rtde, so two emulators (or an emulator and a URSim) cannot serve on
one address at once: ``start_emulator`` checks first and raises ``EmulatorPortsBusy``.
"""

from __future__ import annotations

import os
import select
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hardware.sim.ur_controller.settings import EmulatorSettings
from hardware.sim.ur_controller.side_channel import SideChannel

_EXIT_PORTS_BUSY = 3
# The package root, so the child imports this checkout's hardware package.
_ROOT = Path(__file__).resolve().parents[3]


class EmulatorError(RuntimeError):
    """The emulator could not start or stopped unexpectedly (one line; the log says more)."""


class EmulatorPortsBusy(EmulatorError):
    """A port the emulator needs is taken on that address."""


def ports_in_use(host: str, ports) -> list[int]:
    """The ports of ``ports`` that cannot be bound on ``host`` now (as the emulator binds them)."""
    busy = []
    for port in ports:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            busy.append(port)
        finally:
            s.close()
    return busy


def _busy_error(host: str, busy: list[int]) -> EmulatorPortsBusy:
    return EmulatorPortsBusy(
        f"UR controller emulator: port{'s' if len(busy) > 1 else ''} {', '.join(map(str, busy))} already in use on "
        f"{host} (another emulator, a URSim or a test still running?): stop it, or use another loopback address")


class EmulatorHandle:
    """A running emulator: ``side`` (its side channel), ``stop()``, a context manager."""

    def __init__(self, process: subprocess.Popen, settings: EmulatorSettings, host: str, log_path: Path):
        self.process = process
        self.settings = settings
        self.host = host
        self.log_path = log_path
        self.side = SideChannel(host, settings.ports.side)

    @property
    def alive(self) -> bool:
        return self.process.poll() is None

    def log(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def stop(self, timeout_s: float = 5.0) -> None:
        """Shut the emulator down (side channel first, then SIGTERM, then SIGKILL)."""
        if self.alive:
            try:
                self.side.shutdown()
            except Exception:  # noqa: BLE001 - a dead or silent side channel: signal it instead
                self.process.terminate()
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout_s)
        self.side.close()
        for pipe in (self.process.stdin, self.process.stdout):
            if pipe is not None:
                pipe.close()

    def __enter__(self) -> "EmulatorHandle":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def start_emulator(settings: EmulatorSettings, host: str = "127.0.0.1", *, ready_timeout_s: float = 30.0,
                   log_path: str | os.PathLike | None = None) -> EmulatorHandle:
    """Start ``python -m hardware.sim.ur_controller`` serving on ``host``; returns once every
    port is open. Raises EmulatorPortsBusy if a port is taken, EmulatorError if the process
    dies or does not get ready within ``ready_timeout_s``."""
    busy = ports_in_use(host, settings.ports)
    if busy:
        raise _busy_error(host, busy)
    tmp = Path(tempfile.mkdtemp(prefix="ur-emulator-"))
    settings_path = tmp / "settings.json"
    settings_path.write_text(settings.to_json())
    log = Path(log_path) if log_path is not None else tmp / "emulator.log"
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(_ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    with open(log, "wb") as log_file:
        proc = subprocess.Popen(
            [sys.executable, "-m", "hardware.sim.ur_controller", "--settings", str(settings_path), "--host", host,
             "--exit-with-stdin"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log_file, env=env, cwd=str(_ROOT),
        )
    handle = EmulatorHandle(proc, settings, host, log)
    deadline = time.monotonic() + ready_timeout_s
    line = b""
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], 0.05)
        if ready:
            line = proc.stdout.readline()
            if line.startswith(b"READY"):
                settings_path.unlink(missing_ok=True)  # read; the log stays for a post-mortem
                return handle
        if proc.poll() is not None:
            break
    if proc.poll() is None:
        proc.kill()
    proc.wait()
    last = (handle.log().strip().splitlines() or ["(no output)"])[-1]
    if proc.returncode == _EXIT_PORTS_BUSY:
        raise _busy_error(host, ports_in_use(host, settings.ports) or list(settings.ports))
    raise EmulatorError(f"UR controller emulator did not start within {ready_timeout_s:.0f} s "
                        f"(exit code {proc.returncode}): {last} (log: {log})")
