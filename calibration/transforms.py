"""Small SE(3) helpers on 4x4 homogeneous matrices (``T_to_from``), radians and metres."""

from __future__ import annotations

import math

import cv2
import numpy as np


def homogeneous(R: np.ndarray, t) -> np.ndarray:
    """4x4 from a 3x3 rotation and a translation."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def rot_z(angle: float) -> np.ndarray:
    return rpy_matrix(0.0, 0.0, angle)


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (exact, no general matrix inverse)."""
    R, t = T[:3, :3], T[:3, 3]
    return homogeneous(R.T, -R.T @ t)


def rotation_angle(R: np.ndarray) -> float:
    """Angle of a rotation matrix, radians in [0, pi]."""
    c = (float(np.trace(R)) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, c)))


def pose_difference(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(translation distance m, rotation angle rad) between two poses of the same frame."""
    return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])), rotation_angle(T_a[:3, :3].T @ T_b[:3, :3])


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation closest to M in the Frobenius norm (SVD projection, det = +1)."""
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(U @ Vt)) or 1.0)])
    return U @ D @ Vt


def mean_pose(Ts: list[np.ndarray]) -> np.ndarray:
    """Chordal mean of poses: mean translation, rotation = projection of the mean matrix.
    Good for poses that differ by small angles (what repeated estimates of one pose do)."""
    Ts = np.asarray(Ts, dtype=float)
    return homogeneous(nearest_rotation(Ts[:, :3, :3].mean(axis=0)), Ts[:, :3, 3].mean(axis=0))


def to_rvec_tvec(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rvec, _ = cv2.Rodrigues(np.ascontiguousarray(T[:3, :3]))
    return rvec.reshape(3), T[:3, 3].copy()


def from_rvec_tvec(rvec, tvec) -> np.ndarray:
    R, _ = cv2.Rodrigues(np.asarray(rvec, dtype=float).reshape(3, 1))
    return homogeneous(R, tvec)


def to_params(T: np.ndarray) -> np.ndarray:
    """(6,) rotation vector + translation."""
    r, t = to_rvec_tvec(T)
    return np.concatenate([r, t])


def from_params(p: np.ndarray) -> np.ndarray:
    return from_rvec_tvec(p[:3], p[3:6])


def is_rigid(T: np.ndarray, tol: float = 1e-6) -> str:
    """Why T is not a rigid transform ("" if it is): shape, finiteness, the bottom row, an
    orthonormal rotation with det +1 (to ``tol``)."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        return f"must be 4x4, got {'x'.join(str(s) for s in T.shape)}"
    if not np.all(np.isfinite(T)):
        return "has non-finite entries"
    if np.max(np.abs(T[3] - [0.0, 0.0, 0.0, 1.0])) > tol:
        return "bottom row must be [0, 0, 0, 1]"
    R = T[:3, :3]
    err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if err > tol:
        return f"rotation is not orthonormal (|R^T R - I| = {err:.2g} > {tol:g})"
    if np.linalg.det(R) < 0:
        return "rotation is a reflection (det -1)"
    return ""
