"""``tso-app calibrate``: camera-to-table calibration with a ChArUco board.

Not built yet; replace ``run`` (and extend ``add_arguments``) when it lands.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from tso_app.commands import not_built

if TYPE_CHECKING:
    from tso_app.config import AppConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """No options of its own yet."""


def run(args: argparse.Namespace, cfg: AppConfig) -> int:
    return not_built("calibrate")
