"""UR5e nominal kinematics: the standard Denavit-Hartenberg table and its forward kinematics.

Standard (distal) DH: the transform from frame i-1 to frame i is
``Rz(theta_i) @ Tz(d_i) @ Tx(a_i) @ Rx(alpha_i)``; joint i turns about z_{i-1}. Frame 0 is the
UR controller's "base" frame and frame 6 is the tool flange (z out of the flange face).
Values are Universal Robots' published nominal table. A real arm leaves the factory with its
own kinematic calibration: small corrections to every term of every row (``DHDeltas``: UR's
delta_a, delta_d, delta_alpha, delta_theta), which its controller uses for its own forward
kinematics. They can move the tool by millimetres; the app does not know them, and fits its own
model to the controller's forward kinematics at connect (``hardware.ur5e.kinematics``).

``DHLink.theta`` is a row's joint zero offset: the DH angle is the joint's reading plus it
(zero in the nominal table, ``delta_theta`` in a calibrated one).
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
    theta: float = 0.0  # joint zero offset, rad: the DH angle is the joint reading plus this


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


class DHDeltas(NamedTuple):
    """An arm's kinematic calibration as UR writes it: per joint, the corrections to the
    nominal a (m), d (m), alpha (rad) and theta (rad, the joint's zero)."""

    a: tuple[float, ...] = (0.0,) * 6
    d: tuple[float, ...] = (0.0,) * 6
    alpha: tuple[float, ...] = (0.0,) * 6
    theta: tuple[float, ...] = (0.0,) * 6

    @classmethod
    def from_vector(cls, x) -> "DHDeltas":
        """From 24 values: a, d, alpha, theta, six each."""
        v = [float(t) for t in np.asarray(x, dtype=float).reshape(-1)]
        if len(v) != 24:
            raise ValueError(f"DHDeltas.from_vector: expected 24 values, got {len(v)}")
        return cls(tuple(v[0:6]), tuple(v[6:12]), tuple(v[12:18]), tuple(v[18:24]))

    def vector(self) -> np.ndarray:
        return np.array([*self.a, *self.d, *self.alpha, *self.theta], dtype=float)

    def check(self) -> "DHDeltas":
        """Itself, once every term is six finite numbers (ValueError otherwise)."""
        for name, values in zip(self._fields, self):
            if len(values) != 6 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
                raise ValueError(f"DHDeltas.{name} must be 6 finite numbers, got {values!r}")
        return self

    @property
    def is_zero(self) -> bool:
        return not np.any(self.vector())


def calibrated_table(deltas: DHDeltas, table: tuple[DHLink, ...] = UR5E_DH) -> tuple[DHLink, ...]:
    """The DH table with an arm's calibration added to it, row by row."""
    deltas.check()
    return tuple(link._replace(a=link.a + deltas.a[i], d=link.d + deltas.d[i], alpha=link.alpha + deltas.alpha[i],
                               theta=link.theta + deltas.theta[i])
                 for i, link in enumerate(table))


def table_deltas(table: tuple[DHLink, ...], nominal: tuple[DHLink, ...] = UR5E_DH) -> DHDeltas:
    """The deltas that turn ``nominal`` into ``table`` (the inverse of calibrated_table)."""
    return DHDeltas(tuple(t.a - n.a for t, n in zip(table, nominal)), tuple(t.d - n.d for t, n in zip(table, nominal)),
                    tuple(t.alpha - n.alpha for t, n in zip(table, nominal)),
                    tuple(t.theta - n.theta for t, n in zip(table, nominal)))


def check_table(table) -> tuple[DHLink, ...]:
    """``table`` as a tuple of six DHLinks with finite terms (ValueError otherwise)."""
    table = tuple(table)
    if len(table) != 6 or not all(isinstance(link, DHLink) for link in table):
        raise ValueError("a UR5e DH table must be six DHLink rows")
    for i, link in enumerate(table):
        if not all(math.isfinite(float(v)) for v in (link.a, link.d, link.alpha, link.theta, link.mass, *link.com)):
            raise ValueError(f"DH table row {i + 1}: every term must be finite, got {link!r}")
    return table


def dh_transform(theta: float, link: DHLink) -> np.ndarray:
    """T_{i-1,i} for one joint reading: Rz(theta + link.theta) Tz(d) Tx(a) Rx(alpha)."""
    theta = theta + link.theta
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
    """Tz(d) Tx(a) Rx(alpha): the part of a DH step after its rotation about z (the joint's
    reading and its zero offset are not in it)."""
    return dh_transform(-link.theta, link)


def rz(theta: float) -> np.ndarray:
    """Rz(theta) as a 4x4."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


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
