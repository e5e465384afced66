"""Where to look at the board from: calibration views spread over a cap of a sphere.

A view is the camera's pose in the *view frame* V of the board: origin at the board's centre,
z toward the side the camera looks from (the printed face's normal), x along the board's x,
y = z cross x. The reference view (index 0) looks straight at the centre from ``distance``
with the camera's x along V's x; the others come from that one tilted by up to ``max_tilt``
in a spread of directions (golden-angle azimuths, so any prefix of the list is spread too)
and rolled about the optical axis by up to ``max_roll``. The rotations between views then
turn about many non-parallel axes, which hand-eye calibration needs.

The same views serve both mounts: eye-in-hand moves the camera around a board on the table
(T_base_camera = T_base_V @ T_V_camera); a fixed camera sees a held board moved around in
front of it (T_base_V = T_base_camera @ inv(T_V_camera)).
"""

from __future__ import annotations

import math

import numpy as np

from calibration.board import BoardSpec
from calibration.transforms import homogeneous, invert

_GOLDEN = math.pi * (3.0 - math.sqrt(5.0))


def T_V_board(spec: BoardSpec) -> np.ndarray:
    """The board frame in its view frame V (board z = -V z, board y = -V y)."""
    w, h = spec.size
    return homogeneous(np.diag([1.0, -1.0, -1.0]), (0.0, 0.0, 0.0)) @ homogeneous(np.eye(3), (-w / 2, -h / 2, 0.0))


def view_pose(distance: float, tilt: float, azimuth: float, roll: float, aim=(0.0, 0.0)) -> np.ndarray:
    """T_V_camera: the camera at ``distance`` from the aim point (in V's xy plane), tilted by
    ``tilt`` from V's z toward ``azimuth``, looking at the aim point, rolled by ``roll``."""
    d = np.array([math.sin(tilt) * math.cos(azimuth), math.sin(tilt) * math.sin(azimuth), math.cos(tilt)])
    z = -d
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = math.cos(roll), math.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    p = np.array([aim[0], aim[1], 0.0]) + distance * d
    return homogeneous(np.column_stack([x, y, z]), p)


def calibration_views(n: int, distance: float, *, max_tilt: float = math.radians(24.0),
                      max_roll: float = math.radians(30.0), near: float = 0.75, aim_jitter: float = 0.02,
                      seed: int = 0) -> list[np.ndarray]:
    """``n`` views T_V_camera: the reference view first, then tilted and rolled ones. Tilt,
    distance and roll cycle through three levels each (the most tilted views are the nearest,
    so they stay above the board, not beyond the table's edge)."""
    if n < 1:
        raise ValueError("calibration_views: n must be >= 1")
    rng = np.random.default_rng(seed)
    views = [view_pose(distance, 0.0, 0.0, 0.0)]
    tilts = np.array([0.45, 0.72, 1.0]) * max_tilt
    dists = distance * np.array([1.0, 0.5 * (1.0 + near), near])
    rolls = np.array([1.0, -0.5, 0.0, 0.5, -1.0]) * max_roll
    for k in range(1, n):
        level = k % 3
        aim = rng.uniform(-aim_jitter, aim_jitter, 2)
        views.append(view_pose(dists[level], tilts[level], k * _GOLDEN, rolls[k % 5], aim))
    return views


def eye_in_hand_targets(views: list[np.ndarray], T_base_V: np.ndarray, T_flange_camera: np.ndarray) -> list[np.ndarray]:
    """Flange poses T_base_flange that put the (nominal) wrist camera at each view."""
    X_inv = invert(T_flange_camera)
    return [T_base_V @ v @ X_inv for v in views]


def eye_to_hand_targets(views: list[np.ndarray], T_base_camera: np.ndarray, T_flange_V: np.ndarray) -> list[np.ndarray]:
    """Flange poses that put the held board (its view frame at ``T_flange_V``) in front of the
    fixed camera at each view."""
    V_inv = invert(T_flange_V)
    return [T_base_camera @ invert(v) @ V_inv for v in views]
