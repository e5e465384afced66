"""UR5e nominal kinematics: the standard Denavit-Hartenberg table and its forward kinematics.

Standard (distal) DH: the transform from frame i-1 to frame i is
``Rz(theta_i) @ Tz(d_i) @ Tx(a_i) @ Rx(alpha_i)``; joint i turns about z_{i-1}. Frame 0 is the
UR controller's "base" frame and frame 6 is the tool flange (z out of the flange face).
Values are Universal Robots' published nominal table; a real arm's factory calibration
differs by fractions of a millimetre and lives in its controller, not here.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


class DHLink(NamedTuple):
    """One row of the standard DH table plus the link's inertial data (frame i coordinates)."""

    a: float
    d: float
    alpha: float
    mass: float
    com: tuple[float, float, float]


JOINT_NAMES: tuple[str, ...] = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")

UR5E_DH: tuple[DHLink, ...] = (
    DHLink(0.0, 0.1625, math.pi / 2, 3.761, (0.0, -0.02561, 0.00193)),
    DHLink(-0.425, 0.0, 0.0, 8.058, (0.2125, 0.0, 0.11336)),
    DHLink(-0.3922, 0.0, 0.0, 2.846, (0.15, 0.0, 0.0265)),
    DHLink(0.0, 0.1333, math.pi / 2, 1.37, (0.0, -0.0018, 0.01634)),
    DHLink(0.0, 0.0997, -math.pi / 2, 1.3, (0.0, 0.0018, 0.01634)),
    DHLink(0.0, 0.0996, 0.0, 0.365, (0.0, 0.0, -0.001159)),
)

# Every UR5e joint turns +-360 deg.
JOINT_LOWER: np.ndarray = np.full(6, -2.0 * math.pi)
JOINT_UPPER: np.ndarray = np.full(6, 2.0 * math.pi)
# Hardware maximum joint speeds (UR5e data sheet: 180 deg/s on every joint). The app's safety
# limits (config [safety]) are far lower; these bound what the model may ever be asked.
MAX_JOINT_SPEED: np.ndarray = np.full(6, math.radians(180.0))
# Peak joint torques by joint size (UR5e: size 3 base/shoulder/elbow, size 1 wrists), N m.
MAX_JOINT_TORQUE: np.ndarray = np.array([150.0, 150.0, 150.0, 28.0, 28.0, 28.0])


def dh_transform(theta: float, link: DHLink) -> np.ndarray:
    """T_{i-1,i} for one joint angle: Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(link.alpha), math.sin(link.alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, link.a * ct],
            [st, ct * ca, -ct * sa, link.a * st],
            [0.0, sa, ca, link.d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def fixed_transform(link: DHLink) -> np.ndarray:
    """Tz(d) Tx(a) Rx(alpha): the part of a DH step that does not depend on the joint."""
    return dh_transform(0.0, link)


def fk_dh_frames(q: np.ndarray, table: tuple[DHLink, ...] = UR5E_DH) -> list[np.ndarray]:
    """T_base_i for i = 0..6 (frame 0 is the identity)."""
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape != (len(table),):
        raise ValueError(f"fk_dh: expected {len(table)} joint angles, got {q.shape}")
    frames = [np.eye(4)]
    for theta, link in zip(q, table):
        frames.append(frames[-1] @ dh_transform(float(theta), link))
    return frames


def fk_dh(q: np.ndarray, table: tuple[DHLink, ...] = UR5E_DH) -> np.ndarray:
    """T_base_flange (4x4) at joint angles q (radians) by the standard DH chain."""
    return fk_dh_frames(q, table)[-1]


def within_limits(q: np.ndarray, tol: float = 0.0) -> bool:
    q = np.asarray(q, dtype=float)
    return bool(np.all(q >= JOINT_LOWER - tol) and np.all(q <= JOINT_UPPER + tol))
