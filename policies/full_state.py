"""The critic's full state, read from the twin (paper, Section III-B2; REFERENCE.md "Learning").

The asymmetric push-target critic sees the simulation's exact state instead of the image: the
target and up to ``MAX_OBSTACLES`` (13) nearest obstacles around it, each by pose and bounding
box, plus the target's four distances to the table edges.

Each object is encoded by the 4 corners of its bounding box's footprint (the box's local x-y
rectangle through its centre, in the table frame) in polar coordinates about the target centre
(as the authors' code did): per corner r / R_SCALE, cos(phi), sin(phi) (the angle as cos / sin so
the encoding has no jump at +-pi), then the height of the object's top / H_SCALE and a flag 1 for
a present object. The target comes first, then the obstacles sorted by centre distance to the
target; missing slots are zeros. Objects off the table, or outside the V crop around the target
(matching the visual state, as the paper does), are left out.

Also here: the scripted push-obstacle label (angle from the target to the nearest accessible
obstacle taller than the push height) and a clutter measure for the "sparser" reward.
"""

from __future__ import annotations

import math

import numpy as np

from hardware.sim.ground_truth import box_corners, on_table

MAX_OBSTACLES = 13
PER_OBJECT = 14  # 4 corners x (r, cos, sin) + top height + present flag
R_SCALE = 0.15  # m
H_SCALE = 0.04  # m
EDGE_SCALE = 0.5  # m (REFERENCE: edge distances "each /0.5")
FULL_STATE_DIM = (1 + MAX_OBSTACLES) * PER_OBJECT + 4

__all__ = [
    "FULL_STATE_DIM",
    "MAX_OBSTACLES",
    "ObjectBox",
    "scene_boxes",
    "full_state",
    "full_state_from_twin",
    "push_obstacle_label",
    "clutter_measure",
]


class ObjectBox:
    """One object's ground truth: name, T_table_object, half size."""

    __slots__ = ("name", "T", "half")

    def __init__(self, name: str, T: np.ndarray, half) -> None:
        self.name = name
        self.T = np.asarray(T, dtype=float)
        self.half = np.asarray(half, dtype=float)

    @property
    def xy(self) -> np.ndarray:
        return self.T[:2, 3]

    def footprint_corners(self) -> np.ndarray:
        """4 x 2 corners of the local x-y rectangle through the centre, table frame."""
        hx, hy = self.half[0], self.half[1]
        local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
        return local @ self.T[:2, :2].T + self.T[:2, 3]

    def top(self) -> float:
        return float(box_corners(self.T, self.half)[:, 2].max())


def scene_boxes(twin) -> tuple[ObjectBox, list[ObjectBox], float, float]:
    """(target, obstacles on the table, table half x, half y) from a hardware.sim Twin."""
    w = twin.world
    halves = {o.name: o.half_size for o in twin.scene.objects}
    hx, hy = twin.settings.cell.half_x, twin.settings.cell.half_y
    target = ObjectBox(w.target_name, w.object_pose(w.target_name), halves[w.target_name])
    obstacles = []
    for name in w.object_names:
        if name == w.target_name:
            continue
        T = w.object_pose(name)
        if on_table(T, hx, hy):
            obstacles.append(ObjectBox(name, T, halves[name]))
    return target, obstacles, hx, hy


def _encode(box: ObjectBox, centre: np.ndarray) -> np.ndarray:
    rel = box.footprint_corners() - centre
    r = np.linalg.norm(rel, axis=1)
    phi = np.arctan2(rel[:, 1], rel[:, 0])
    corners = np.stack([r / R_SCALE, np.cos(phi), np.sin(phi)], axis=1).ravel()
    return np.concatenate([corners, [box.top() / H_SCALE, 1.0]])


def full_state(target: ObjectBox, obstacles: list[ObjectBox], half_x: float, half_y: float,
               crop_half: float) -> np.ndarray:
    """The full-state vector (FULL_STATE_DIM float32). crop_half: half side of the V crop (m);
    obstacles whose centre lies outside that square around the target are left out."""
    c = target.xy
    out = np.zeros(FULL_STATE_DIM, np.float32)
    out[:PER_OBJECT] = _encode(target, c)
    near = [o for o in obstacles if np.all(np.abs(o.xy - c) <= crop_half)]
    near.sort(key=lambda o: float(np.linalg.norm(o.xy - c)))
    for i, o in enumerate(near[:MAX_OBSTACLES]):
        out[(i + 1) * PER_OBJECT:(i + 2) * PER_OBJECT] = _encode(o, c)
    edges = np.array([half_x - c[0], c[0] + half_x, half_y - c[1], c[1] + half_y])
    out[-4:] = edges / EDGE_SCALE
    return out


def full_state_from_twin(twin, spec) -> np.ndarray:
    target, obstacles, hx, hy = scene_boxes(twin)
    crop_half = 0.5 * spec.crop_px * spec.pixel_size
    return full_state(target, obstacles, hx, hy, crop_half)


def _point_polygon_distance(p: np.ndarray, poly: np.ndarray) -> float:
    """Distance from point p to a convex polygon (0 inside)."""
    edges = np.roll(poly, -1, axis=0) - poly
    rel = p - poly
    cross = edges[:, 0] * rel[:, 1] - edges[:, 1] * rel[:, 0]
    if np.all(cross >= 0) or np.all(cross <= 0):
        return 0.0
    L2 = np.maximum((edges * edges).sum(1), 1e-18)
    t = np.clip((rel * edges).sum(1) / L2, 0.0, 1.0)
    proj = poly + t[:, None] * edges
    return float(np.linalg.norm(proj - p, axis=1).min())


def push_obstacle_label(target: ObjectBox, obstacles: list[ObjectBox], spec, target_height: float,
                        radius: float) -> float | None:
    """Scripted push-obstacle angle: toward the centre of the nearest obstacle (footprint distance
    from the target centre) whose top is above the push height (target_height + finger_margin)
    and whose footprint reaches into the push disc of ``radius``; None when there is none."""
    c = target.xy
    z_push = target_height + spec.finger_margin
    best, best_d = None, math.inf
    for o in obstacles:
        if o.top() <= z_push:
            continue
        d = _point_polygon_distance(c, o.footprint_corners())
        if d < radius and d < best_d:
            best, best_d = o, d
    if best is None:
        return None
    v = best.xy - c
    return float(math.atan2(v[1], v[0]))


def clutter_measure(obstacle_distances: dict[str, float], radius: float = 0.06) -> float:
    """How crowded the target is: sum over obstacles of max(0, radius - footprint distance).
    A push that lowers it made the clutter around the target sparser."""
    return float(sum(max(0.0, radius - d) for d in obstacle_distances.values()))
