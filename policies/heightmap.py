"""Table-frame heightmap H and orthographic colour image from one RGB-D frame.

Every valid depth pixel is back-projected (OpenCV pinhole, depth = z in metres, 0 = no reading),
moved to the table frame with T_table_camera, and splatted into a ``TableGrid`` cell, keeping
the highest point per cell (the top surface, as a downward camera sees it). The colour of that
highest point becomes the cell's colour.

Missing data: a cell that received no point (missing depth, occlusion behind a tall object, or
a sparse pixel footprint) takes the height and colour of the nearest cell that did receive one.
So a hole never turns into table inside an object nor into an obstacle on bare table: it
repeats whatever was measured around it. ``project_rgbd`` also returns which cells were
measured, for callers that want to know.

Cells whose centre is off the table surface are 0 (height) and black (colour): the features see
the table surface only. Heights below the table are clipped to 0; points more than
``spec.max_point_height`` above it (the arm, the tool) are ignored.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from policies.grid import TableGrid

__all__ = ["HeightmapResult", "heightmap_from_rgbd", "project_rgbd", "fill_holes_nearest"]


@dataclass(frozen=True)
class HeightmapResult:
    H: np.ndarray  # rows x cols float32, metres above the table
    color: np.ndarray  # rows x cols x 3 uint8 RGB
    observed: np.ndarray  # rows x cols bool: table cell that received at least one depth point
    points: int  # depth points that landed in the grid
    table_cells: int  # cells on the table surface

    @property
    def hole_fraction(self) -> float:
        """Fraction of the table cells that were filled from neighbours."""
        return float(1.0 - self.observed.sum() / self.table_cells) if self.table_cells else 1.0


@lru_cache(maxsize=8)
def _pixel_rays(width: int, height: int, fx: float, fy: float, cx: float, cy: float):
    """Normalised image coordinates (x/z, y/z) of every pixel, flattened, float32."""
    u = (np.arange(width, dtype=np.float32) - np.float32(cx)) / np.float32(fx)
    v = (np.arange(height, dtype=np.float32) - np.float32(cy)) / np.float32(fy)
    xr = np.broadcast_to(u[None, :], (height, width)).ravel().copy()
    yr = np.broadcast_to(v[:, None], (height, width)).ravel().copy()
    xr.setflags(write=False)
    yr.setflags(write=False)
    return xr, yr


def fill_holes_nearest(observed: np.ndarray, *images: np.ndarray) -> tuple[np.ndarray, ...]:
    """Copy into every unobserved cell the value of the nearest observed cell (L2), for each
    image (2-D or 3-D with the same rows x cols). Images are returned filled (copies)."""
    if observed.all() or not observed.any():
        return tuple(np.array(im, copy=True) for im in images)
    holes = (~observed).astype(np.uint8)
    _, labels = cv2.distanceTransformWithLabels(holes, cv2.DIST_L2, 3, labelType=cv2.DIST_LABEL_PIXEL)
    flat_obs = np.flatnonzero(observed.ravel())
    lut = np.zeros(int(labels.max()) + 1, dtype=np.int64)
    lut[labels.ravel()[flat_obs]] = flat_obs
    src = lut[labels.ravel()]
    out = []
    for im in images:
        rows_cols = observed.size
        flat = im.reshape(rows_cols, -1)
        out.append(flat[src].reshape(im.shape))
    return tuple(out)


def project_rgbd(frame, T_table_camera: np.ndarray, grid: TableGrid, spec) -> HeightmapResult:
    """Splat an RGB-D frame into ``grid``. See the module docstring for the rules."""
    depth = np.asarray(frame.depth)
    color = np.asarray(frame.color)
    h, w = depth.shape
    K = frame.intrinsics
    if (K.width, K.height) != (w, h):
        K = K.scaled(w, h)
    T = np.asarray(T_table_camera, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"T_table_camera must be 4x4, got {T.shape}")
    xr, yr = _pixel_rays(w, h, float(K.fx), float(K.fy), float(K.cx), float(K.cy))

    d_all = depth.ravel()
    # d > 0 is False for NaN; the < inf check drops +inf.
    idx = np.flatnonzero((d_all > 0) & (d_all < np.inf))
    d = d_all[idx]
    xi, yi = xr[idx], yr[idx]
    R = T[:3, :3].astype(np.float32)
    t = T[:3, 3].astype(np.float32)
    # p_table = R @ (d * [x, y, 1]) + t
    X = (R[0, 0] * xi + R[0, 1] * yi + R[0, 2]) * d + t[0]
    Y = (R[1, 0] * xi + R[1, 1] * yi + R[1, 2]) * d + t[1]
    Z = (R[2, 0] * xi + R[2, 1] * yi + R[2, 2]) * d + t[2]

    ps = np.float32(grid.pixel_size)
    col = np.floor((X - np.float32(grid.x_min)) / ps).astype(np.int32)
    row = np.floor((np.float32(grid.y_max) - Y) / ps).astype(np.int32)
    keep = (col >= 0) & (col < grid.cols) & (row >= 0) & (row < grid.rows) & (Z <= spec.max_point_height)
    lin = row[keep] * grid.cols + col[keep]
    Z = Z[keep]
    src = idx[keep]

    n_cells = grid.rows * grid.cols
    hmax = np.full(n_cells, -np.inf, dtype=np.float32)
    np.maximum.at(hmax, lin, Z)
    # colour of the highest point of each cell (ties: any of them)
    top = Z >= hmax[lin]
    col_flat = np.zeros((n_cells, 3), dtype=np.uint8)
    col_flat[lin[top]] = color.reshape(-1, 3)[src[top]]

    observed = np.isfinite(hmax).reshape(grid.shape)
    H = np.where(observed.ravel(), hmax, 0.0).astype(np.float32).reshape(grid.shape)
    C = col_flat.reshape(grid.rows, grid.cols, 3)
    H, C = fill_holes_nearest(observed, H, C)

    table = grid.table_mask()
    np.maximum(H, 0.0, out=H)
    H[~table] = 0.0
    C[~table] = 0
    return HeightmapResult(H=H, color=C, observed=observed & table, points=int(lin.size),
                           table_cells=int(table.sum()))


def heightmap_from_rgbd(frame, T_table_camera: np.ndarray, grid: TableGrid, spec) -> tuple[np.ndarray, np.ndarray]:
    """(H float32 rows x cols, metres above the table; colour uint8 rows x cols x 3 RGB).

    ``frame`` is a hardware.types.RGBDFrame; ``T_table_camera`` the camera pose in the table
    frame (OpenCV camera axes); ``spec`` a FeatureSpec (uses max_point_height).
    """
    r = project_rgbd(frame, T_table_camera, grid, spec)
    return r.H, r.color
