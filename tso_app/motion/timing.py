"""Time scaling: joint paths through IK waypoints, timed rest to rest within the limits.

Each part of a plan is time-scaled on its own with a trapezoidal profile (at rest at both
ends) so that the tool's Cartesian speed stays at most the part's speed and no joint exceeds
``LIMIT_MARGIN`` times the safety gate's speed and acceleration limits.
"""

from __future__ import annotations

import math

import numpy as np

from hardware.types import JointTrajectory
from tso_app.motion.arm import ArmModel
from tso_app.motion.settings import CARTESIAN_ACC, SAMPLE_DT, PlanningSettings, SafetyLimits

# Plan at this fraction of the safety gate's joint speed/acceleration limits, so that
# rounding and the corners of the interpolated joint path never trip the gate.
LIMIT_MARGIN = 0.9


def _trapezoid_times(length: float, v_max: float, a_max: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample times and path positions s(t) of a rest-to-rest trapezoid over [0, length]."""
    if length <= 0.0:
        return np.zeros(1), np.zeros(1)
    t_acc = v_max / a_max
    if a_max * t_acc**2 >= length:  # triangle: never reaches v_max
        t_acc = math.sqrt(length / a_max)
        v_max = a_max * t_acc
        t_flat = 0.0
    else:
        t_flat = (length - a_max * t_acc**2) / v_max
    total = 2.0 * t_acc + t_flat
    n = max(2, int(math.ceil(total / dt)))
    t = np.linspace(0.0, total, n + 1)
    s = np.where(
        t < t_acc,
        0.5 * a_max * t**2,
        np.where(
            t < t_acc + t_flat,
            0.5 * a_max * t_acc**2 + v_max * (t - t_acc),
            length - 0.5 * a_max * np.clip(total - t, 0.0, None) ** 2,
        ),
    )
    s[-1] = length
    return t, s


class JointPath:
    """A C1 joint path through waypoints: cubic Hermite in the path parameter s.

    Tangents are the three-point finite differences (one-sided at the ends), so the path
    passes through every IK solution with no velocity jump at the waypoints. A plain
    piecewise-linear path would have a corner (an unbounded acceleration) at each one.
    """

    def __init__(self, s: np.ndarray, q: np.ndarray) -> None:
        self.s, self.q = np.asarray(s, float), np.asarray(q, float)
        h = np.diff(self.s)
        d = np.diff(self.q, axis=0) / h[:, None]
        m = np.empty_like(self.q)
        m[0], m[-1] = d[0], d[-1]
        if len(h) > 1:
            m[1:-1] = (h[1:, None] * d[:-1] + h[:-1, None] * d[1:]) / (h[:-1] + h[1:])[:, None]
        self.h, self.m = h, m

    def __call__(self, s: np.ndarray) -> np.ndarray:
        s = np.clip(np.asarray(s, float), self.s[0], self.s[-1])
        k = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.h) - 1)
        h = self.h[k][:, None]
        u = ((s - self.s[k]) / self.h[k])[:, None]
        u2, u3 = u * u, u * u * u
        return (
            (2 * u3 - 3 * u2 + 1) * self.q[k] + (u3 - 2 * u2 + u) * h * self.m[k]
            + (-2 * u3 + 3 * u2) * self.q[k + 1] + (u3 - u2) * h * self.m[k + 1]
        )

    def max_slope(self) -> float:
        """max_j |dq_j/ds| over the path (sampled finely within each piece)."""
        u = np.linspace(0.0, 1.0, 9)
        k = np.repeat(np.arange(len(self.h)), len(u))
        uu = np.tile(u, len(self.h))[:, None]
        h = self.h[k][:, None]
        dq = self.q[k + 1] - self.q[k]
        deriv = (
            (6 * uu**2 - 6 * uu) * dq / h + (3 * uu**2 - 4 * uu + 1) * self.m[k] + (3 * uu**2 - 2 * uu) * self.m[k + 1]
        )
        return float(np.max(np.abs(deriv)))

    def max_curvature(self) -> float:
        """max_j |d2q_j/ds2| (linear within a piece, so the piece ends bound it)."""
        h = self.h[:, None]
        dq = np.diff(self.q, axis=0)
        a0 = 6 * dq / h**2 - (4 * self.m[:-1] + 2 * self.m[1:]) / h
        a1 = -6 * dq / h**2 + (2 * self.m[:-1] + 4 * self.m[1:]) / h
        return float(max(np.max(np.abs(a0)), np.max(np.abs(a1))))


def time_path(
    q: np.ndarray,
    s: np.ndarray,
    tool_speed_per_s: float,
    tool_acc_per_s: float,
    safety: SafetyLimits,
) -> tuple[np.ndarray, np.ndarray]:
    """Time-scale the joint path through q (K x 6) at path positions s, rest to rest.

    ``tool_speed_per_s`` / ``tool_acc_per_s`` bound ds/dt and d2s/dt2 (the tool's Cartesian
    limits). The joint limits bound them further: qdot = q' sdot and
    qddot = q'' sdot^2 + q' sddot, so with half of the acceleration budget for each term,
    sdot <= sqrt(a/2 / max|q''|) and sddot <= a/2 / max|q'|.
    """
    if len(s) < 2 or s[-1] <= 0.0:
        return np.zeros(1), q[:1].copy()
    path = JointPath(s, q)
    slope, curv = path.max_slope(), path.max_curvature()
    v_lim = LIMIT_MARGIN * safety.joints.max_speed
    a_lim = LIMIT_MARGIN * safety.joints.max_acc
    v, a = tool_speed_per_s, tool_acc_per_s
    if slope > 0.0:
        v = min(v, v_lim / slope)
    if curv > 1e-9:
        v = min(v, math.sqrt(0.5 * a_lim / curv))
        a = min(a, 0.5 * a_lim / max(slope, 1e-12))
    elif slope > 0.0:
        a = min(a, a_lim / slope)
    t, ss = _trapezoid_times(float(s[-1]), v, a, SAMPLE_DT)
    return t, path(ss)


def joint_move(q_from: np.ndarray, q_to: np.ndarray, settings: PlanningSettings,
               arm: ArmModel | None) -> tuple[np.ndarray, np.ndarray]:
    """(times, positions) of a straight joint-space move, rest to rest, within the joint speed
    and acceleration limits, and within the transfer speed at the fingertip when ``arm`` is
    given (a joint line is a curve in space: its fingertip path is sampled)."""
    if np.max(np.abs(q_to - q_from)) < 1e-9:
        return np.zeros(1), q_from[None, :].copy()
    path = np.stack([q_from, q_to])
    s = np.array([0.0, 1.0])
    v_s = a_s = math.inf
    if arm is not None:
        u = np.linspace(0.0, 1.0, 41)
        pts = arm.site_positions([q_from + x * (q_to - q_from) for x in u], arm.fingertip_site)
        dp_ds = float(np.max(np.linalg.norm(np.diff(pts, axis=0), axis=1) / np.diff(u)))
        if dp_ds > 1e-9:
            v_s = settings.motion.transfer_speed / dp_ds
            a_s = CARTESIAN_ACC / dp_ds
    return time_path(path, s, v_s, a_s, settings.safety)


def concatenate(parts: list[tuple[str, np.ndarray, np.ndarray]]) -> JointTrajectory:
    """Join rest-to-rest parts; each part's first point is the previous part's last."""
    times, qs, labels = [np.zeros(1)], [parts[0][2][:1]], [parts[0][0]]
    t_end = 0.0
    for label, t, q in parts:
        if len(t) < 2:
            continue  # a part that does not move
        times.append(t_end + t[1:])
        qs.append(q[1:])
        labels += [label] * (len(t) - 1)
        t_end += float(t[-1])
    return JointTrajectory(np.concatenate(times), np.concatenate(qs, axis=0), labels)
