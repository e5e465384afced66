"""``python -m hardware.sim.ur_controller --settings FILE [--host 127.0.0.1]``: serve the UR
controller emulator until the side channel says "shutdown", or SIGINT / SIGTERM.

Prints one line ``READY <rtde> <dashboard> <script> <side>`` on stdout once every port is
open (the launcher waits for it); if a port is taken it prints one line on stderr starting
with ``PORTS BUSY`` and exits with code 3. Logs go to stderr. With ``--exit-with-stdin`` (the launcher's way) it also stops
when its stdin closes, so it never outlives the process that started it.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

EXIT_PORTS_BUSY = 3


def _shutdown_at_eof(server) -> None:
    try:
        while sys.stdin.buffer.read(4096):
            pass
    except (OSError, ValueError):
        pass
    server.shutdown()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hardware.sim.ur_controller", description=__doc__.splitlines()[0])
    p.add_argument("--settings", required=True, help="EmulatorSettings as JSON: a file path, or - for stdin")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    p.add_argument("--exit-with-stdin", action="store_true",
                   help="shut down when stdin closes (the launcher's process ended)")
    args = p.parse_args(argv)

    from hardware.sim.ur_controller.server import EmulatorServer
    from hardware.sim.ur_controller.settings import EmulatorSettings

    text = sys.stdin.read() if args.settings == "-" else open(args.settings, encoding="utf-8").read()
    settings = EmulatorSettings.from_json(text)
    server = EmulatorServer(settings, args.host)
    try:
        server.bind()
    except OSError as e:
        print(f"PORTS BUSY on {args.host}: {e.strerror}", file=sys.stderr, flush=True)
        return EXIT_PORTS_BUSY

    def on_signal(signum, frame):  # noqa: ARG001
        server.shutdown()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if args.exit_with_stdin:
        # The launcher holds our stdin open; EOF means it died: do not outlive it.
        threading.Thread(target=_shutdown_at_eof, args=(server,), daemon=True).start()
    ports = settings.ports
    print(f"READY {ports.rtde} {ports.dashboard} {ports.script} {ports.side}", flush=True)
    server.serve_forever()
    return 0


if __name__ == "__main__":
    sys.exit(main())
