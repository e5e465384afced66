"""The table plane in depth images: back-projection, a RANSAC plane fit, and the table pose
corrected by it.

The board gives the table's pose in full, but its tilt comes from one small plane; the depth
image sees the whole table. So the fitted plane replaces the board's estimate of the table
normal and height, while x, y and the yaw (which a plane cannot see) stay the board's.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from calibration.transforms import homogeneous


class Plane(NamedTuple):
    """n . p = d, with unit normal n; fitted to ``inliers`` of ``points`` points, RMS
    distance of the inliers ``rms`` (m)."""

    normal: np.ndarray
    d: float
    inliers: int
    points: int
    rms: float


class PlaneFitError(ValueError):
    """Too few points, or no plane supported by enough of them."""


def depth_points(depth: np.ndarray, K: np.ndarray, T_frame_camera: np.ndarray, stride: int = 4) -> np.ndarray:
    """(M, 3) points of the valid depth readings (every ``stride``-th pixel), in the frame of
    ``T_frame_camera``. Depth is z along the optical axis (OpenCV), 0 = no reading."""
    v, u = np.mgrid[0:depth.shape[0]:stride, 0:depth.shape[1]:stride]
    z = depth[v, u].astype(float)
    ok = z > 0
    u, v, z = u[ok], v[ok], z[ok]
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    P = np.column_stack([x, y, z])
    return P @ T_frame_camera[:3, :3].T + T_frame_camera[:3, 3]


def _plane_through(P: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane through points (SVD of the centred points)."""
    c = P.mean(axis=0)
    _, _, Vt = np.linalg.svd(P - c, full_matrices=False)
    n = Vt[2]
    return n, float(n @ c)


def fit_plane_ransac(points: np.ndarray, threshold: float, *, iterations: int = 300, min_inlier_fraction: float = 0.3,
                     up: np.ndarray | None = None, seed: int = 0) -> Plane:
    """The plane with the most points within ``threshold`` (m), refitted by least squares to
    them. ``up``: the normal is turned to point along it (e.g. the table's z)."""
    P = np.asarray(points, float)
    if len(P) < 50:
        raise PlaneFitError(f"{len(P)} points; need at least 50")
    rng = np.random.default_rng(seed)
    best_count, best = -1, None
    for _ in range(iterations):
        a, b, c = P[rng.choice(len(P), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-9:
            continue
        n /= norm
        count = int(np.count_nonzero(np.abs(P @ n - n @ a) < threshold))
        if count > best_count:
            best_count, best = count, (n, float(n @ a))
    if best is None or best_count < min_inlier_fraction * len(P):
        raise PlaneFitError(f"no plane holds {min_inlier_fraction:.0%} of the {len(P)} points")
    n, d = best
    for _ in range(2):  # refit to the inliers, then once more to the refit's inliers
        inl = np.abs(P @ n - d) < threshold
        n, d = _plane_through(P[inl])
    if up is not None and n @ up < 0:
        n, d = -n, -d
    inl = np.abs(P @ n - d) < threshold
    rms = float(np.sqrt(np.mean((P[inl] @ n - d) ** 2)))
    return Plane(n, d, int(inl.sum()), len(P), rms)


def table_on_plane(T_base_table: np.ndarray, plane: Plane) -> np.ndarray:
    """The table pose moved onto the plane (base frame): z = the plane's normal, origin = the
    old origin projected onto the plane, x = the old x projected into it."""
    n, d = plane.normal, plane.d
    if n @ T_base_table[:3, 2] < 0:
        n, d = -n, -d
    o = T_base_table[:3, 3]
    o = o - (n @ o - d) * n
    x = T_base_table[:3, 0] - (T_base_table[:3, 0] @ n) * n
    x /= np.linalg.norm(x)
    return homogeneous(np.column_stack([x, np.cross(n, x), n]), o)


def table_points(points_base: np.ndarray, T_base_table: np.ndarray, half_x: float, half_y: float, *,
                 exclude: list[tuple[np.ndarray, np.ndarray]] = (), edge_margin: float = 0.01,
                 max_height: float = 0.03) -> np.ndarray:
    """The points that can be table: inside the table's outline (less ``edge_margin``), within
    ``max_height`` of its plane (as T_base_table has it), outside every ``exclude`` rectangle
    ((lo, hi) xy corners in the table frame, e.g. the board)."""
    R, o = T_base_table[:3, :3], T_base_table[:3, 3]
    q = (points_base - o) @ R  # rows: R^T (p - o), the table frame
    keep = (np.abs(q[:, 0]) < half_x - edge_margin) & (np.abs(q[:, 1]) < half_y - edge_margin)
    keep &= np.abs(q[:, 2]) < max_height
    for lo, hi in exclude:
        inside = (q[:, 0] > lo[0]) & (q[:, 0] < hi[0]) & (q[:, 1] > lo[1]) & (q[:, 1] < hi[1])
        keep &= ~inside
    return points_base[keep]
