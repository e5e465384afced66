"""An exact orthographic heightmap of box scenes, rasterised from the boxes' poses.

The twin's objects are boxes, i.e. convex polytopes {p : n_i . p <= d_i}. Seen from straight
above, the top surface of one over a point (x, y) is the lowest of its upward-facing face
planes there, and the point is covered when that is above the highest downward-facing plane.
Taking the highest box per cell gives the heightmap and which object is on top (the target
mask). Same answer as ray casting straight down, without a ray per cell; ray casting
(hardware/sim/raycast.py) remains the general path and the check of this one.
"""

from __future__ import annotations

import numpy as np

from hardware.sim.raycast import RayGrid

_NORMALS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=float)


def box_heightmap(boxes, grid: RayGrid) -> tuple[np.ndarray, np.ndarray]:
    """boxes: iterable of (T_table_box 4x4, half_size (3,), label int). Returns (H float32,
    label of the top box per cell, -1 where only table)."""
    H = np.zeros((grid.rows, grid.cols), np.float32)
    top = np.full((grid.rows, grid.cols), -1, np.int32)
    xs = grid.x0 + grid.pixel * np.arange(grid.cols)
    ys = grid.y0 - grid.pixel * np.arange(grid.rows)
    for T, half, label in boxes:
        half = np.asarray(half, dtype=float)
        R, c = T[:3, :3], T[:3, 3]
        if c[2] + np.abs(R[2]) @ half <= 0.0:  # entirely below the table surface
            continue
        # Footprint bounds -> the cells to look at.
        ext = np.abs(R[:2]) @ half
        c0 = int(np.searchsorted(xs, c[0] - ext[0]))
        c1 = int(np.searchsorted(xs, c[0] + ext[0], side="right"))
        r0 = int(np.searchsorted(-ys, -(c[1] + ext[1])))
        r1 = int(np.searchsorted(-ys, -(c[1] - ext[1]), side="right"))
        if c0 >= c1 or r0 >= r1:
            continue
        X, Y = np.meshgrid(xs[c0:c1], ys[r0:r1])
        n = _NORMALS @ R.T  # face normals in the table frame
        d = np.abs(_NORMALS) @ half + n @ c  # n_i . p <= d_i
        up, down = n[:, 2] > 1e-9, n[:, 2] < -1e-9
        # Vertical faces (n_z = 0) bound the footprint directly.
        side = ~(up | down)
        inside = np.ones(X.shape, bool)
        for i in np.nonzero(side)[0]:
            inside &= n[i, 0] * X + n[i, 1] * Y <= d[i] + 1e-12
        z_top = np.min([(d[i] - n[i, 0] * X - n[i, 1] * Y) / n[i, 2] for i in np.nonzero(up)[0]], axis=0)
        if down.any():
            z_bot = np.max([(d[i] - n[i, 0] * X - n[i, 1] * Y) / n[i, 2] for i in np.nonzero(down)[0]], axis=0)
            inside &= z_top >= z_bot
        z_top = np.where(inside, np.clip(z_top, 0.0, None), 0.0).astype(np.float32)
        sub_h, sub_t = H[r0:r1, c0:c1], top[r0:r1, c0:c1]
        higher = inside & (z_top > sub_h)
        sub_h[higher] = z_top[higher]
        sub_t[higher] = label
    return H, top


def world_box_heightmap(world, grid: RayGrid) -> tuple[np.ndarray, np.ndarray]:
    """(H, geom id of the top object per cell or -1) for a TwinWorld, like raycast_heightmap.
    Boxes only: a scene with other shapes (hardware.sim.shapes) needs ray casting or a camera."""
    if world.scene.has_shapes:
        raise ValueError("the boxes top view sees boxes only; this scene has other shapes (use the raycast or "
                         "render view)")
    boxes = [(world.object_pose(o.name), o.half_size, world.object_geom[o.name]) for o in world.scene.objects]
    return box_heightmap(boxes, grid)
