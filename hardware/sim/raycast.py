"""Depth without OpenGL: a near-orthographic heightmap of the scene by MuJoCo ray casting.

Rays start from one point high above the grid (mj_multiRay casts from a single point), so
the view is almost orthographic: at 3 m a 2 cm tall box at the table's edge is displaced by
under 2 mm. Only the objects (geom group 2) are cast against: a ray that misses them all is
table (height 0). The finger and the arm are invisible to it, as they are out of the real
camera's view when it observes.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

RAY_SOURCE_HEIGHT = 3.0


@dataclass(frozen=True)
class RayGrid:
    """Cell centres of a grid in the table frame: x along columns, y along rows (row 0 = +y)."""

    x0: float  # x of column 0
    y0: float  # y of row 0
    pixel: float
    rows: int
    cols: int

    @classmethod
    def square(cls, center: tuple[float, float], half_extent: float, pixel: float) -> "RayGrid":
        n = int(round(2 * half_extent / pixel))
        return cls(center[0] - (n - 1) / 2 * pixel, center[1] + (n - 1) / 2 * pixel, pixel, n, n)

    def xy(self) -> tuple[np.ndarray, np.ndarray]:
        xs = self.x0 + self.pixel * np.arange(self.cols)
        ys = self.y0 - self.pixel * np.arange(self.rows)
        return np.meshgrid(xs, ys)


def grid_rays(world, grid: RayGrid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rays of raycast_heightmap: (source in the base frame, unit directions N x 3 in the
    base frame, the same in the table frame), one per cell, row-major."""
    X, Y = grid.xy()
    n = X.size
    T = world.T_base_table
    src_t = np.array([X.mean(), Y.mean(), RAY_SOURCE_HEIGHT])
    pts_t = np.stack([X.ravel(), Y.ravel(), np.zeros(n)], axis=1)
    vec_t = pts_t - src_t
    vec_t /= np.linalg.norm(vec_t, axis=1, keepdims=True)
    src = T[:3, :3] @ src_t + T[:3, 3]
    vec = vec_t @ T[:3, :3].T
    return src, vec, vec_t


def cast_rays(world, src: np.ndarray, vec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(geom id, distance) of the first object each ray hits (-1: none). Each ray's answer
    depends on that ray only, so casting a subset gives the subset's answers."""
    n = len(vec)
    gid = np.zeros(n, dtype=np.int32)
    dist = np.zeros(n)
    # Objects only: a ray that hits none of them lands on the table (height 0); the table,
    # floor and walls would only cost time (cells off the table are cleared by the features).
    groups = np.array([0, 0, 1, 0, 0, 0], dtype=np.uint8)
    mujoco.mj_multiRay(world.model, world.data, src, np.ascontiguousarray(vec).ravel(), groups, True, -1,
                       gid, dist, None, n, 10.0)
    return gid, dist


def raycast_heightmap(world, grid: RayGrid) -> tuple[np.ndarray, np.ndarray]:
    """(H float32 rows x cols table-relative heights, geom id per cell, -1 = nothing hit)."""
    src, vec, vec_t = grid_rays(world, grid)
    gid, dist = cast_rays(world, src, vec)
    z = RAY_SOURCE_HEIGHT + dist * vec_t[:, 2]
    z[gid < 0] = 0.0
    H = np.clip(z, 0.0, None).reshape(grid.rows, grid.cols).astype(np.float32)
    return H, gid.reshape(grid.rows, grid.cols)
