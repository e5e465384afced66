"""The MuJoCo twin of the cell: world, scene generators, ground truth, camera, robot, fingertip.

Import the pieces from their modules (``hardware.sim.twin``, ``hardware.sim.camera`` …).
This package file imports nothing that loads MuJoCo: the config's schema reads plain modules
of this package (``hardware.sim.randomize``'s limits) while it validates a file, and MuJoCo
reads ``MUJOCO_GL`` once, on import, so it must not be loaded before the CLI has chosen the
GL backend (``tso_app.glsetup``).
"""
