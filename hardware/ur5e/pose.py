"""UR pose vectors ``[x, y, z, rx, ry, rz]`` (metres; rotation vector = axis * angle, radians)
and 4x4 transforms. Numpy only."""

from __future__ import annotations

import numpy as np


def rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle) of a rotation matrix."""
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(c))
    if angle < 1e-9:
        return np.zeros(3)
    if np.pi - angle < 1e-6:  # half turn: the axis from the diagonal, signs from the off-diagonal
        axis = np.sqrt(np.maximum((np.diag(R) + 1.0) / 2.0, 0.0))
        i = int(np.argmax(axis))
        for j in range(3):
            if j != i and R[i, j] < 0:
                axis[j] = -axis[j]
        return axis / np.linalg.norm(axis) * angle
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w / (2.0 * np.sin(angle)) * angle


def rotvec_matrix(v: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues)."""
    v = np.asarray(v, dtype=float)
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.eye(3)
    k = v / angle
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def pose_to_matrix(pose) -> np.ndarray:
    """[x, y, z, rx, ry, rz] as a 4x4 transform."""
    p = np.asarray(pose, dtype=float)
    T = np.eye(4)
    T[:3, :3] = rotvec_matrix(p[3:6])
    T[:3, 3] = p[:3]
    return T


def matrix_to_pose(T: np.ndarray) -> np.ndarray:
    return np.concatenate([T[:3, 3], rotvec(T[:3, :3])])


def rotation_angle_between(a, b) -> float:
    """The angle (rad) of the rotation taking pose a's orientation to pose b's."""
    R = rotvec_matrix(np.asarray(a, float)[3:6]).T @ rotvec_matrix(np.asarray(b, float)[3:6])
    return float(np.linalg.norm(rotvec(R)))
