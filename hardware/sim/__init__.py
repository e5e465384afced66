"""The MuJoCo twin of the cell: world, scene generators, ground truth, camera, robot, fingertip.

Import the pieces from their modules (``hardware.sim.twin``, ``hardware.sim.camera`` …);
this package file stays light so importing it does not compile or render anything.
"""

from hardware.sim.cell import CellSpec
from hardware.sim.scene import ObjectSpec, SceneSpec
from hardware.sim.twin import Twin, TwinSettings

__all__ = ["CellSpec", "ObjectSpec", "SceneSpec", "Twin", "TwinSettings"]
