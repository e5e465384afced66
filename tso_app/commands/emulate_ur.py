"""``tso-app emulate-ur``: serve the UR controller emulator (the twin's UR5e at the home pose)
for any ur-rtde client, until Ctrl-C.

RTDE on 30004, the dashboard on 29999, the script port 30003 and the emulator's side channel
(JSON lines, ``hardware.sim.ur_controller.side_channel``) on 30100, all on ``--host``. Point
``[robot] host`` at it and ``driver = "ur5e"`` to run the real driver against the twin.
Not yet listed in ``tso_app.cli.COMMANDS`` (the lead adds it there).
"""

from __future__ import annotations

import argparse
import time
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from tso_app.config import AppConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")


def run(args: argparse.Namespace, cfg: AppConfig) -> int:
    from hardware.sim.ur_controller import EmulatorPortsBusy, start_emulator
    from tso_app.cell import ur_emulator_settings
    from tso_app.errors import BadInput
    from tso_app.runtime.stopping import hold_signals

    settings = ur_emulator_settings(cfg)
    try:
        emu = start_emulator(settings, args.host)
    except EmulatorPortsBusy as e:
        raise BadInput(str(e)) from None
    p = settings.ports
    print(f"UR controller emulator on {args.host}: RTDE {p.rtde}, dashboard {p.dashboard}, script {p.script}, "
          f"side channel {p.side} (JSON lines); the twin arm at the home pose. Ctrl-C stops it.", flush=True)
    try:
        while emu.alive:
            time.sleep(0.2)
    finally:  # Ctrl-C, SIGTERM, SIGHUP (Interrupted): the CLI exits 130 / 143 / 129 once it has stopped
        with hold_signals(what="stopping the emulator", raise_after=True):
            emu.stop()
    print(f"the emulator stopped (exit code {emu.process.returncode}); log: {emu.log_path}")
    return 1
