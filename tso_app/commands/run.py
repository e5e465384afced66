"""``tso-app run``: run episodes on the UR5e and RealSense (or on the twin with --fake).

Not built yet; replace ``run`` (and extend ``add_arguments``) when it lands.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from tso_app.commands import not_built

if TYPE_CHECKING:
    from tso_app.config import AppConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--fake", action="store_true", help="use the MuJoCo twin instead of the real cell")


def run(args: argparse.Namespace, cfg: AppConfig) -> int:
    return not_built("run")
