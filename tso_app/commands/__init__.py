"""One module per ``tso-app`` command, registered in ``tso_app.cli.COMMANDS``.

A command module provides::

    def add_arguments(parser: argparse.ArgumentParser) -> None: ...
    def run(args: argparse.Namespace, cfg: tso_app.config.AppConfig) -> int: ...

``--config`` and ``--set`` are added by the CLI for every command, and ``cfg`` arrives loaded,
validated and with the overrides applied. Keep module-level imports light (no mujoco, torch
or drivers): the CLI imports the module to build its parser, before the GL backend is chosen.
Refuse bad input by raising ``tso_app.errors.BadInput`` (exit 2); let ``hardware.HardwareFault``
propagate (exit 3) once the robot is in the safe state.
"""

from __future__ import annotations

import argparse
import sys


def whole_number(minimum: int):
    """An argparse type: a whole number >= minimum, with a message naming the value."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} must be >= {minimum}")
        return value

    return parse


positive = whole_number(1)
seed = whole_number(0)


def number(low: float, high: float, *, low_open: bool = False):
    """An argparse type: a finite number in [low, high] ((low, high] with low_open)."""
    import math

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(value) or value < low or value > high or (low_open and value == low):
            lo = "(" if low_open else "["
            raise argparse.ArgumentTypeError(f"{value} must be in {lo}{low:g}, {high:g}]")
        return value

    return parse


def robot_choice(args: argparse.Namespace, cfg):
    """(fake, cfg) for a command that moves an arm (check, home): the twin with --fake or when the
    config's robot driver is the twin; --rtde only with the twin; --host into [robot] host."""
    from tso_app.errors import BadInput

    fake = args.fake or (args.robot is None and cfg.robot.driver == "twin")
    if args.rtde and not fake:
        raise BadInput("the UR controller emulator runs the twin's arm; use it with --fake", field="--rtde")
    if args.host is not None:
        from tso_app.config import apply_overrides

        cfg = apply_overrides(cfg, "robot.host", args.host)
    return fake, cfg
