"""A twin whose world is run by the UR controller emulator in another process.

With ``run --fake --rtde`` the twin's UR5e and its objects live in the emulator
(``hardware.sim.ur_controller``), moved by the real UR5e driver over ur-rtde. The app's twin
camera and ground truth look at a local copy of that world, put in the emulator's state (arm
joints, every object's pose) through the emulator's side channel before they read it. New
scenes are generated here, as for any twin, and loaded into both worlds.
"""

from __future__ import annotations

import time

from hardware.errors import RobotDisconnected
from hardware.sim.scene import SceneSpec
from hardware.sim.twin import Twin, TwinSettings
from hardware.sim.ur_controller.side_channel import SideChannel, SideChannelError, mirror_world

# A read of the world within this long of the last sync uses that sync (one capture reads the
# world many times; the arm does not move between them).
_FRESH_S = 0.05


class MirroredTwin(Twin):
    """Twin (the same settings the emulator was built with) mirrored from ``side``."""

    def __init__(self, settings: TwinSettings, side: SideChannel):
        super().__init__(settings)
        self.side = side
        self._synced = -1.0
        self.syncs = 0

    @property
    def world(self):
        world = super().world
        now = time.monotonic()
        if now - self._synced > _FRESH_S:
            mirror_world(world, self._side_call(self.side.state))
            self._synced = time.monotonic()
            self.syncs += 1
        return world

    def load(self, scene: SceneSpec):
        world = super().load(scene)
        self._side_call(self.side.load_scene, scene)  # the arm stays where the emulator has it
        self._synced = -1.0
        return world

    @staticmethod
    def _side_call(fn, *args):
        """An emulator that does not answer (frozen, killed) is the emulated cell's hardware
        fault, as its controller's lost link is: the run ends in the safe state (exit 3)."""
        try:
            return fn(*args)
        except SideChannelError as e:
            raise RobotDisconnected(f"the UR controller emulator's world cannot be read: {e}") from None
