"""Manual check of a real UR5e: ``python -m hardware.ur5e --check --host IP``.

Connects as the driver does (Remote Control required; ur-rtde uploads its control script,
which stops any program running on the controller), prints the controller's software,
modes, TCP offset and payload against the push rod's, the joints, the flange pose (nominal
DH of the measured joints), the controller's own TCP pose and the TCP force, then
disconnects. It moves nothing. Exit code 0: ready to move; 4: connected but not ready (the
lines say why); 3: could not connect.

The push rod values below are for this check only; the app takes them from its config.
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m hardware.ur5e", description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", required=True, help="connect, print the state, move nothing")
    p.add_argument("--host", required=True, help="the controller's IP address")
    p.add_argument("--connect-timeout", type=float, default=5.0, help="seconds (default 5)")
    p.add_argument("--frequency", type=float, default=500.0, help="RTDE rate, Hz (default 500)")
    p.add_argument("--rod-length", type=float, default=0.15, help="push rod: flange to fingertip centre, m (0.15)")
    p.add_argument("--payload", type=float, default=0.15, help="push rod + camera + bracket, kg (0.15)")
    p.add_argument("--payload-cog", type=float, nargs=3, default=(0.0, -0.028, 0.045), metavar=("X", "Y", "Z"),
                   help="its centre of gravity in the flange frame, m (0 -0.028 0.045)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from hardware.errors import DriverUnavailable, HardwareFault
    from hardware.types import JointLimits
    from hardware.ur5e.dh import JOINT_LOWER, JOINT_NAMES, JOINT_UPPER
    from hardware.ur5e.driver import UR5eRobot
    from hardware.ur5e.pose import matrix_to_pose
    from hardware.ur5e.settings import UR5eSettings, push_rod_tcp

    try:
        settings = UR5eSettings(
            host=args.host, connect_timeout_s=args.connect_timeout, rtde_frequency_hz=args.frequency,
            # Nothing moves in the check; the limits only have to be valid.
            limits=JointLimits(lower=tuple(JOINT_LOWER), upper=tuple(JOINT_UPPER), max_speed=0.1, max_acc=0.1,
                               max_step=0.1),
            start_tolerance=math.radians(1.0), contact_force_limit=12.0, push_force_limit=50.0, push_guard_force=None,
            tcp_offset=push_rod_tcp(args.rod_length),
            tcp_tolerance=0.001, tcp_rotation_tolerance=math.radians(1.0), payload_mass=args.payload,
            payload_tolerance=0.05, payload_cog=tuple(args.payload_cog), payload_cog_tolerance=0.01, watchdog_hz=10.0,
            kinematics_tolerance=0.0005, kinematics_dir=None,  # fitted and reported, not stored
        )
    except ValueError as e:
        print(f"python -m hardware.ur5e: {e}", file=sys.stderr)
        return 2
    robot = UR5eRobot(settings)
    try:
        robot.connect()
    except (HardwareFault, DriverUnavailable) as e:
        print(f"not connected: {e}", file=sys.stderr)
        return 3
    try:
        report = robot.check_report()
        for line in report.lines:
            print(line)
        q = robot.joint_positions()
        print("joints (deg):    " + "  ".join(f"{n} {math.degrees(v):8.2f}" for n, v in zip(JOINT_NAMES, q)))
        flange = matrix_to_pose(robot.flange_pose())
        print("flange (DH):     " + _pose(flange))
        status = robot.status()
        print(f"driver status:   {status.mode.value}" + (f" ({status.message})" if status.message else ""))
        print("ready to move" if report.ready else "NOT ready to move: see above")
        return 0 if report.ready else 4
    except HardwareFault as e:
        print(f"check failed: {e}", file=sys.stderr)
        return 3
    finally:
        robot.disconnect()


def _pose(p) -> str:
    p = np.asarray(p, dtype=float)
    return f"xyz {p[0]:+.4f} {p[1]:+.4f} {p[2]:+.4f} m  rotvec {p[3]:+.4f} {p[4]:+.4f} {p[5]:+.4f} rad"


if __name__ == "__main__":
    sys.exit(main())
