"""Servo stream timing: the real UR5e driver (ur-rtde in its own process) streaming a 4 s, 20 deg
move to the UR controller emulator, 3 times; per cycle of the 2 ms stream, the wall time and
the late cycles (> 3 ms). The emulator binds fixed ports, so run it in a namespace of its own:

    ip netns exec NS env PYTHONPATH=. python tests/scripts/servo_cycle_timing.py
"""
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ur_helpers import smooth_move  # noqa: E402

from hardware import liveness  # noqa: E402
from hardware.sim.ur_controller import start_emulator  # noqa: E402
from hardware.ur5e.driver import UR5eRobot  # noqa: E402
from tso_app.cell import ur5e_settings, ur_emulator_settings  # noqa: E402
from tso_app.config import load_config  # noqa: E402

cfg = load_config(None)
with start_emulator(ur_emulator_settings(cfg)) as emu:
    emu.side.load_scene(emu.side.scene(), joints=cfg.robot.home_joints)
    robot = UR5eRobot(ur5e_settings(cfg, host="127.0.0.1"))
    robot.connect()
    for i in range(3):
        q0 = robot.joint_positions()
        sign = 1 if i % 2 == 0 else -1
        t0 = time.monotonic()
        robot.execute(smooth_move(q0, q0 + sign * np.radians([20, 0, 0, 0, 0, 0]), 4.0))
        e = robot.last_execution
        print(f"run {i}: wall {time.monotonic() - t0:.2f} s, stream {e.duration_s:.2f} s for {e.cycles} cycles "
              f"({e.duration_s / e.cycles * 1000:.2f} ms/cycle), late {e.late_cycles}, max cycle {e.max_cycle_s * 1000:.1f} ms",
              flush=True)
        liveness.check_in()
    robot.disconnect()
