"""Twin: one twin cell session — the settings, the current scene and its compiled world.

The camera, robot and fingertip pusher all look at `twin.world`, which is rebuilt for every
new scene, so one set of drivers serves a whole evaluation.

With a randomisation profile (``TwinSettings.randomization``, hardware.sim.randomize) every new
scene draws its episode (``twin.draw``) from the scene seed: the scene's objects and contacts,
the true camera against the believed one, the lights; the drivers read the rest of the draw
(the camera its noise, the finger its speed and offset). Without one, ``twin.draw`` is None
and nothing is drawn.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from hardware.sim.cell import CellSpec
from hardware.sim.ground_truth import GroundTruth, ground_truth, world_ground_truth
from hardware.sim.randomize import (
    EpisodeDraw,
    ObjectRandomizer,
    RandomizationRanges,
    SceneDraws,
    draw_episode,
    episode_rngs,
)
from hardware.sim.scene import SceneSpec
from hardware.sim.scenes import ENVS, GeneratorSettings, generate_scene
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
    randomization: RandomizationRanges | None = None  # None: the plain twin


class Twin:
    def __init__(self, settings: TwinSettings):
        self.settings = settings
        self.scene: SceneSpec | None = None
        self.draw: EpisodeDraw | None = None
        self._world: TwinWorld | None = None

    @property
    def has_scene(self) -> bool:
        return self._world is not None

    @property
    def world(self) -> TwinWorld:
        if self._world is None:
            raise RuntimeError("twin: no scene loaded yet (call new_scene or load)")
        return self._world

    def world_options(self) -> WorldOptions:
        s = self.settings
        opts = WorldOptions(
            mode=s.mode, timestep=s.timestep, fingertip_radius=s.fingertip_radius,
            overhead_camera=s.overhead_camera, offscreen_size=s.offscreen_size,
            arm_spec=s.arm_spec, home_joints=s.home_joints,
        )
        d = self.draw
        if d is None:
            return opts
        arm_spec = s.arm_spec
        if arm_spec is not None:  # the true wrist camera: the settings' mount, moved by the draw
            from hardware.ur5e.model import matrix_rpy, offset_transform

            T = offset_transform(arm_spec.mount_offset_xyz, arm_spec.mount_offset_rpy) @ d.T_camera_offset
            arm_spec = dataclasses.replace(arm_spec, mount_offset_xyz=tuple(float(v) for v in T[:3, 3]),
                                           mount_offset_rpy=matrix_rpy(T[:3, :3]))
        return dataclasses.replace(opts, arm_spec=arm_spec, contact=d.contact, light_scale=d.light_scale,
                                   overhead_offset=d.T_camera_offset if s.overhead_camera else None)

    def load(self, scene: SceneSpec, draw: EpisodeDraw | None = None) -> TwinWorld:
        self.scene = scene
        self.draw = draw
        self._world = TwinWorld(scene, self.settings.cell, self.world_options())
        return self._world

    def new_scene(self, env: str, seed: int) -> SceneSpec:
        ranges = self.settings.randomization
        if ranges is None:
            scene = generate_scene(env, seed, self.settings.cell, self.settings.generator)
            self.load(scene)
            return scene
        k = ENVS.index(env) if env in ENVS else 0  # generate_scene names an unknown env
        draw = draw_episode(ranges, env, k, seed)
        draws = SceneDraws(ObjectRandomizer(ranges, episode_rngs(k, seed)[1]), draw.contact)
        scene = generate_scene(env, seed, self.settings.cell, self.settings.generator, draws)
        self.load(scene, draw)
        return scene

    def draw_record(self) -> dict | None:
        """The current episode's draws, for its record (None on a plain twin): the episode's,
        and each object's shape, mass, friction and colour."""
        if self.draw is None:
            return None
        objects = [{"name": o.name, "shape": o.shape, "half_size": list(o.half_size), "mass": o.mass,
                    "friction": o.friction, "rgba": list(o.rgba)} for o in self.scene.objects]
        return self.draw.to_dict() | {"objects": objects}

    def ground_truth(self, d_sing: float) -> GroundTruth:
        w = self.world
        if self.scene.has_shapes:
            return world_ground_truth(w, self.scene.target.name, self.settings.cell.half_x, self.settings.cell.half_y,
                                      d_sing)
        halves = {o.name: o.half_size for o in self.scene.objects}
        return ground_truth(w.poses(), halves, self.scene.target.name, self.settings.cell.half_x,
                            self.settings.cell.half_y, d_sing)
