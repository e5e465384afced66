"""Geometry of the twin cell that does not depend on the scene: table, walls, floor."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Walls of Env-3 (REFERENCE.md): four fixed boxes, half-size 0.25 x 0.01 x 0.03, at +-0.26 m.
WALL_HALF = (0.25, 0.01, 0.03)
WALL_OFFSET = 0.26
TABLE_THICKNESS = 0.02


@dataclass(frozen=True, kw_only=True)
class CellSpec:
    """The cell's fixed geometry: the table pose in the robot base frame, its size (full
    extents) and whether walls stand on its edges (Env-3; a real cell's bin)."""

    T_base_table: np.ndarray
    size_x: float
    size_y: float
    walls: bool

    @property
    def half_x(self) -> float:
        return self.size_x / 2

    @property
    def half_y(self) -> float:
        return self.size_y / 2

    def wall_boxes(self) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
        """(centre in table frame, half-size) of the four walls, sized to this table."""
        hx, hy = self.half_x, self.half_y
        t, h = WALL_HALF[1], WALL_HALF[2]
        return [
            ((0.0, hy + t, h), (hx + 2 * t, t, h)),
            ((0.0, -hy - t, h), (hx + 2 * t, t, h)),
            ((hx + t, 0.0, h), (t, hy, h)),
            ((-hx - t, 0.0, h), (t, hy, h)),
        ]


def pose_matrix(pos, quat_wxyz) -> np.ndarray:
    w, x, y, z = quat_wxyz
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = pos
    return T


def matrix_quat(R: np.ndarray) -> tuple[float, float, float, float]:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).ravel())
    return tuple(float(v) for v in q)
