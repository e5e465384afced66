"""Twin: one twin cell session — the settings, the current scene and its compiled world.

The camera, robot and fingertip pusher all look at `twin.world`, which is rebuilt for every
new scene, so one set of drivers serves a whole evaluation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hardware.sim.cell import CellSpec
from hardware.sim.ground_truth import GroundTruth, ground_truth
from hardware.sim.scene import SceneSpec
from hardware.sim.scenes import GeneratorSettings, generate_scene
from hardware.sim.world import TwinWorld, WorldOptions


@dataclass
class TwinSettings:
    cell: CellSpec
    mode: str = "arm"  # "arm" | "fingertip"
    timestep: float = 0.002
    fingertip_radius: float = 0.005
    arm_spec: object | None = None
    home_joints: np.ndarray | None = None
    overhead_camera: bool = True
    offscreen_size: tuple[int, int] = (1280, 720)
    generator: GeneratorSettings = field(default_factory=GeneratorSettings)


class Twin:
    def __init__(self, settings: TwinSettings):
        self.settings = settings
        self.scene: SceneSpec | None = None
        self._world: TwinWorld | None = None

    @property
    def world(self) -> TwinWorld:
        if self._world is None:
            raise RuntimeError("twin: no scene loaded yet (call new_scene or load)")
        return self._world

    def world_options(self) -> WorldOptions:
        s = self.settings
        return WorldOptions(
            mode=s.mode, timestep=s.timestep, fingertip_radius=s.fingertip_radius,
            overhead_camera=s.overhead_camera, offscreen_size=s.offscreen_size,
            arm_spec=s.arm_spec, home_joints=s.home_joints,
        )

    def load(self, scene: SceneSpec) -> TwinWorld:
        self.scene = scene
        self._world = TwinWorld(scene, self.settings.cell, self.world_options())
        return self._world

    def new_scene(self, env: str, seed: int) -> SceneSpec:
        scene = generate_scene(env, seed, self.settings.cell, self.settings.generator)
        self.load(scene)
        return scene

    def ground_truth(self, d_sing: float) -> GroundTruth:
        w = self.world
        halves = {o.name: o.half_size for o in self.scene.objects}
        return ground_truth(w.poses(), halves, self.scene.target.name, self.settings.cell.half_x,
                            self.settings.cell.half_y, d_sing)
