"""Plain description of a twin scene: the objects on the table, in the table frame.

A scene is data, not a MuJoCo model: the generators produce one, the world builds a model
from it, and `scene.json` serialises it, so a scene can be inspected, stored and rebuilt.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from hardware.sim.strict_json import finite_dumps

TARGET_RGBA = (0.9, 0.1, 0.1, 1.0)  # the target's distinct colour (red; HSV H ~ 0)


@dataclass
class ObjectSpec:
    name: str
    half_size: tuple[float, float, float]
    pos: tuple[float, float, float]  # table frame, centre of the box
    quat: tuple[float, float, float, float]  # table frame, (w, x, y, z)
    is_target: bool = False
    rgba: tuple[float, float, float, float] = (0.3, 0.5, 0.8, 1.0)
    mass: float = 0.05
    # Randomised twins only (hardware.sim.randomize); a plain twin's objects keep the defaults,
    # which scene.json leaves out: the shape family, its parts (hardware.sim.shapes: what
    # MuJoCo collides with; none = the box of half_size, which is otherwise the parts'
    # bounding box) and the sliding friction (None = the twin's default).
    shape: str = "box"
    parts: tuple = ()
    friction: float | None = None


@dataclass
class SceneSpec:
    env: str
    seed: int
    objects: list[ObjectSpec]
    info: dict = field(default_factory=dict)

    @property
    def target(self) -> ObjectSpec:
        return next(o for o in self.objects if o.is_target)

    @property
    def obstacles(self) -> list[ObjectSpec]:
        return [o for o in self.objects if not o.is_target]

    @property
    def has_shapes(self) -> bool:
        """Whether any object is not a plain box (its ground truth then measures geometry)."""
        return any(o.parts for o in self.objects)

    def to_json(self) -> str:
        data = asdict(self)
        for o in data["objects"]:  # a plain twin's scene.json stays what it always was
            for key, default in _RANDOMISED_DEFAULTS.items():
                if o[key] == default:
                    del o[key]
        return finite_dumps(data, f"scene {self.env} seed {self.seed}", indent=2)

    @classmethod
    def from_dict(cls, data: dict) -> "SceneSpec":
        objs = [ObjectSpec(**{k: tuple(v) if isinstance(v, list) else v for k, v in o.items()}) for o in data["objects"]]
        # Walls are cell geometry (hardware.sim.cell.CellSpec), not part of a scene: a "walls"
        # key of an older scene.json is ignored.
        return cls(env=data["env"], seed=data["seed"], objects=objs, info=data.get("info", {}))


_RANDOMISED_DEFAULTS = {"shape": "box", "parts": (), "friction": None}


def yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2)))
