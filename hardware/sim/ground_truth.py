"""Ground truth of a twin scene: poses, bounding boxes, singulation and "fell off the table".

Singulation follows the paper's simulation: the target is singulated when every obstacle
still on the table is farther than d_sing from it, measured bounding box to bounding box
(here: between the boxes' footprints on the table plane, which handles tilted boxes too).
A scene with shapes other than boxes (hardware.sim.shapes) measures the true geometry instead:
the distance between the objects' geoms (MuJoCo's mj_geomDistance), ``world_ground_truth``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)


def box_corners(T_table_obj: np.ndarray, half_size) -> np.ndarray:
    """8 x 3 corners of a box in the table frame."""
    local = _CORNERS * np.asarray(half_size, dtype=float)
    return local @ T_table_obj[:3, :3].T + T_table_obj[:3, 3]


def convex_hull_2d(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull (monotone chain) of N x 2 points."""
    pts = np.unique(np.round(points, 9), axis=0)
    if len(pts) <= 2:
        return pts
    pts = pts[np.lexsort((pts[:, 1], pts[:, 0]))]

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list = []
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def footprint(T_table_obj: np.ndarray, half_size) -> np.ndarray:
    return convex_hull_2d(box_corners(T_table_obj, half_size)[:, :2])


def _overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex polygons."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1)
        pa, pb = a @ normals.T, b @ normals.T
        if np.any((pa.max(0) < pb.min(0)) | (pb.max(0) < pa.min(0))):
            return False
    return True


def _point_segment_dist(p: np.ndarray, s0: np.ndarray, s1: np.ndarray) -> np.ndarray:
    """Distances of points p (N x 2) to segments s0->s1 (M x 2): N x M."""
    d = s1 - s0
    L2 = np.maximum((d * d).sum(1), 1e-18)
    t = np.clip(((p[:, None, :] - s0[None]) * d[None]).sum(2) / L2[None], 0.0, 1.0)
    proj = s0[None] + t[..., None] * d[None]
    return np.linalg.norm(p[:, None, :] - proj, axis=2)


def polygon_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Minimum distance between two convex polygons (0 when they overlap)."""
    if _overlap(a, b):
        return 0.0
    da = _point_segment_dist(a, b, np.roll(b, -1, axis=0)).min()
    db = _point_segment_dist(b, a, np.roll(a, -1, axis=0)).min()
    return float(min(da, db))


@dataclass(frozen=True)
class GroundTruth:
    target_pose: np.ndarray  # T_table_target
    target_fell: bool  # off the table (or below its surface)
    target_flipped: bool
    obstacle_distances: dict[str, float]  # footprint distance target -> each obstacle on the table
    d_sing: float
    positions: dict[str, np.ndarray] = field(default_factory=dict)  # every object's centre, table frame

    @property
    def nearest_obstacle_distance(self) -> float:
        return min(self.obstacle_distances.values()) if self.obstacle_distances else float("inf")

    @property
    def singulated(self) -> bool:
        return (not self.target_fell) and self.nearest_obstacle_distance > self.d_sing


def on_table(T: np.ndarray, half_x: float, half_y: float, tol: float = 0.0) -> bool:
    x, y, z = T[:3, 3]
    return abs(x) <= half_x + tol and abs(y) <= half_y + tol and z > -0.005


def ground_truth(poses: dict[str, np.ndarray], half_sizes: dict[str, tuple], target: str,
                 half_x: float, half_y: float, d_sing: float) -> GroundTruth:
    Tt = poses[target]
    fell = not on_table(Tt, half_x, half_y)
    flipped = bool(Tt[2, 2] < 0.5)  # the target's z axis no longer points up
    ft = footprint(Tt, half_sizes[target])
    dists = {}
    for name, T in poses.items():
        if name == target or not on_table(T, half_x, half_y):
            continue
        dists[name] = polygon_distance(ft, footprint(T, half_sizes[name]))
    return GroundTruth(Tt, fell, flipped, dists, d_sing, {n: T[:3, 3].copy() for n, T in poses.items()})


# Geometry distances are exact up to this (a farther obstacle is reported this far): well past
# any d_sing and the clutter measure's radius.
GEOMETRY_DISTMAX = 0.5


def object_distance(world, a: str, b: str, distmax: float = GEOMETRY_DISTMAX) -> float:
    """Smallest distance between any geom of object a and any of object b (0 when they touch
    or interpenetrate), at the world's current geom poses."""
    m, d = world.model, world.data
    best = distmax
    for ga in world.object_geoms[a]:
        for gb in world.object_geoms[b]:
            best = min(best, mujoco.mj_geomDistance(m, d, ga, gb, distmax, None))
    return max(0.0, float(best))


def world_ground_truth(world, target: str, half_x: float, half_y: float, d_sing: float) -> GroundTruth:
    """``ground_truth`` with the true geometry distances (any shapes) of a TwinWorld."""
    mujoco.mj_kinematics(world.model, world.data)  # the geoms where the bodies are now
    poses = world.poses()
    Tt = poses[target]
    dists = {name: object_distance(world, target, name) for name, T in poses.items()
             if name != target and on_table(T, half_x, half_y)}
    return GroundTruth(Tt, not on_table(Tt, half_x, half_y), bool(Tt[2, 2] < 0.5), dists, d_sing,
                       {n: T[:3, 3].copy() for n, T in poses.items()})


def largest_displacement(before: GroundTruth, after: GroundTruth) -> float:
    """How far the object that moved most moved between two ground truths (m)."""
    moved = [float(np.linalg.norm(after.positions[n] - p)) for n, p in before.positions.items() if n in after.positions]
    return max(moved, default=0.0)
