"""What a robot driver checks before it moves, whatever the caller already checked.

``trajectory_problems`` is the joint-space half of the safety gate: every value finite, the
first point at the measured joints, positions inside the joint range, no jump between
consecutive points, speeds and accelerations (from rest at the start, to rest at the end)
within the limits. The app's gate (``tso_app.motion.gate``) runs it too, and adds the
Cartesian checks (workspace box, table clearance, self collision), which need the cell.

Every driver that moves an arm (the twin's, the UR5e's) calls it in ``execute`` and refuses a
trajectory it returns reasons for, so a bug above the driver can never send a motion that
breaks the limits the driver was built with.
"""

from __future__ import annotations

import math

import numpy as np

from hardware.types import JointLimits, JointTrajectory
from hardware.ur5e.dh import JOINT_NAMES

# Relative slack on the speed / acceleration comparisons (float rounding of a trajectory
# planned exactly at a limit).
_REL_SLACK = 1e-6


def _joint(j: int) -> str:
    return JOINT_NAMES[j] if j < len(JOINT_NAMES) else f"joint {j + 1}"


def _where(traj: JointTrajectory, i: int) -> str:
    label = traj.segments[i] if traj.segments else ""
    return f"t={traj.times[i]:.2f} s" + (f" ({label})" if label else "")


def trajectory_problems(
    traj: JointTrajectory,
    limits: JointLimits,
    q_measured: np.ndarray | None = None,
    start_tolerance: float = 0.0,
) -> list[str]:
    """Reasons the trajectory must not run on an arm with these limits (empty: it may).

    ``q_measured``: the joints the arm is at now; the first point must be within
    ``start_tolerance`` (radians, every joint) of them. None skips that check (planning
    ahead of time). One reason per kind of violation, naming the first or worst place.
    """
    P = np.asarray(traj.positions, dtype=float)
    t = np.asarray(traj.times, dtype=float)
    if P.ndim != 2 or P.shape[1] != limits.dof or len(t) == 0:
        return [f"trajectory must be N x {limits.dof} joint positions with N >= 1, got {P.shape}"]
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(t))):
        return ["trajectory has non-finite joint positions or times"]
    reasons: list[str] = []
    if q_measured is not None:
        q = np.asarray(q_measured, dtype=float).reshape(-1)
        if q.shape != (limits.dof,) or not np.all(np.isfinite(q)):
            return [f"measured joints must be {limits.dof} finite values, got {q}"]
        if not (math.isfinite(start_tolerance) and start_tolerance >= 0):
            return [f"start tolerance must be finite and >= 0, got {start_tolerance}"]
        off = np.abs(P[0] - q)
        if off.max() > start_tolerance:
            j = int(np.argmax(off))
            reasons.append(
                f"start: the first point is {math.degrees(off[j]):.2f} deg from the measured {_joint(j)} "
                f"(tolerance {math.degrees(start_tolerance):.2f} deg): the trajectory was planned from elsewhere"
            )
    lo, hi = np.asarray(limits.lower), np.asarray(limits.upper)
    bad = (P < lo - 1e-9) | (P > hi + 1e-9)
    if bad.any():
        i, j = (int(x) for x in np.argwhere(bad)[0])
        reasons.append(
            f"joint limit: {_joint(j)} at {math.degrees(P[i, j]):.1f} deg outside "
            f"[{math.degrees(lo[j]):.0f}, {math.degrees(hi[j]):.0f}] deg at {_where(traj, i)}"
        )
    if len(t) < 2:
        return reasons
    dq, dt = np.diff(P, axis=0), np.diff(t)
    step = np.abs(dq).max(axis=1)
    if (step > limits.max_step).any():
        i = int(np.argmax(step))
        reasons.append(
            f"joint jump: {math.degrees(step[i]):.1f} deg between consecutive points > "
            f"{math.degrees(limits.max_step):.1f} deg at {_where(traj, i + 1)} "
            f"({int((step > limits.max_step).sum())} points)"
        )
    v = dq / dt[:, None]
    if (np.abs(v) > limits.max_speed * (1 + _REL_SLACK)).any():
        i, j = (int(x) for x in np.unravel_index(int(np.argmax(np.abs(v))), v.shape))
        reasons.append(
            f"joint speed: {_joint(j)} {math.degrees(abs(v[i, j])):.1f} deg/s > "
            f"{math.degrees(limits.max_speed):.1f} deg/s at {_where(traj, i + 1)}"
        )
    # Accelerations between points, and from rest at the start / to rest at the end.
    acc = [v[:1] / dt[:1, None], v[-1:] / dt[-1:, None]]
    if len(v) >= 2:
        acc.append(np.diff(v, axis=0) / (0.5 * (dt[1:] + dt[:-1]))[:, None])
    a = np.abs(np.concatenate(acc, axis=0))
    if (a > limits.max_acc * (1 + _REL_SLACK)).any():
        i, j = (int(x) for x in np.unravel_index(int(np.argmax(a)), a.shape))
        reasons.append(
            f"joint acceleration: {_joint(j)} {math.degrees(a[i, j]):.0f} deg/s^2 > "
            f"{math.degrees(limits.max_acc):.0f} deg/s^2 (or not at rest at the ends)"
        )
    return reasons
