"""``tso-app home``: move the arm slowly to the observation pose ([robot] home_joints_deg),
after a person confirms. The way back after a protective stop has been cleared (on the real
arm, ``unlock`` it first: ``--unlock`` asks the controller after a second confirmation).

The move is planned and gated like any motion, at FIRST_MOTION_SCALE of the configured speeds.
``--fake`` moves the twin, ``--fake --rtde`` the twin through the UR controller emulator and
the real UR5e driver; ``--yes`` answers the prompt on the twin only.
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

import numpy as np

from tso_app.commands import robot_choice
from tso_app.errors import BadInput

if TYPE_CHECKING:
    from tso_app.config import AppConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from tso_app.cell.drivers import real_robot_drivers

    where = parser.add_mutually_exclusive_group()
    where.add_argument("--fake", action="store_true", help="the twin's arm")
    where.add_argument("--robot", choices=real_robot_drivers(), default=None, help="the real arm (default: [robot] driver)")
    parser.add_argument("--rtde", action="store_true", help="with --fake: through the UR controller emulator")
    parser.add_argument("--host", default=None, metavar="IP", help="the UR5e controller's address")
    parser.add_argument("--unlock", action="store_true", help="real arm: unlock a protective stop first (asks)")
    parser.add_argument("--yes", action="store_true", help="answer the prompt (the twin only: the real arm always asks)")


def run(args: argparse.Namespace, cfg: AppConfig) -> int:
    from tso_app import cell
    from tso_app.errors import OperatorStopped
    from tso_app.cell.session import FIRST_MOTION_SCALE
    from tso_app.runtime.stopping import hold_signals

    fake, cfg = robot_choice(args, cfg)
    real = not fake
    if (real or not args.yes) and not sys.stdin.isatty():
        raise BadInput("moving the arm needs a person's confirmation, and stdin is not a terminal", field="home")
    # The planner first (its kinematics compile): once connected, the main loop keeps checking in.
    planner = cell.make_planner(cfg, speed_scale=FIRST_MOTION_SCALE)
    robot, closers, twin = _robot(cfg, fake, args.rtde)
    try:
        robot.connect()
        if args.unlock:
            if not real:
                raise BadInput("the twin has no protective stop to unlock here", field="--unlock")
            if _ask("unlock the protective stop (the cause is removed, the cell is clear)?", False):
                robot.unlock_protective_stop(confirm=True)
        q = robot.joint_positions()
        q_home = cfg.robot.home_joints
        if np.max(np.abs(q - q_home)) < np.radians(0.05):
            print("tso-app home: the arm is at the observation pose already")
            return 0
        plan = planner.plan_joint_move(q, q_home)
        if not plan.ok:
            print(f"tso-app home: cannot move home safely: {plan.reason}; move the arm by hand (freedrive) "
                  "nearer the observation pose", file=sys.stderr)
            return 4
        what = (f"move to the observation pose, {np.degrees(np.max(np.abs(q_home - q))):.0f} deg at most on a joint, "
                f"{plan.trajectory.duration:.1f} s at {FIRST_MOTION_SCALE:.0%} speed")
        if not _ask(f"{what}. The arm moves now: go?", args.yes and not real):
            print("tso-app home: not moved")
            return 0
        robot.execute(plan.trajectory)
        print("tso-app home: at the observation pose")
        return 0
    except OperatorStopped as e:  # the end of input or a terminal gone at a prompt
        print(f"tso-app home: not moved ({e})", file=sys.stderr)
        return 0
    finally:
        with hold_signals(raise_after=True):  # a signal now: the arm is stopped first (exit 130 / 143 / 129)
            try:
                robot.stop()
                robot.disconnect()
            finally:
                for close in closers:
                    close()


def _ask(question: str, yes: bool) -> bool:
    from tso_app.runtime.prompt import yes as ask_yes

    return yes or ask_yes(f"  {question} [y/N] > ", "the home prompt")


def _robot(cfg, fake: bool, rtde: bool):
    """(robot, closers, twin): the driver home moves."""
    from hardware.factory import make_robot
    from tso_app import cell

    if fake and rtde:
        from tso_app.cell.session import _emulated_arm

        twin, robot, closers = _emulated_arm(cfg, cfg.episode.env, None)
        return robot, closers, twin
    if fake:
        twin = cell.make_twin(cfg, "arm")
        twin.new_scene(cfg.episode.env, 0)
        return make_robot("twin", cell.twin_robot_settings(cfg), twin=twin), [], twin
    driver = cell.real_robot_driver(cfg)
    return make_robot(driver, cell.robot_settings(cfg, driver)), [], None
