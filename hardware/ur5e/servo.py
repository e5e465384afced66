"""A timed joint trajectory as the servo stream the UR5e driver sends: one point per RTDE
period, linearly interpolated between the trajectory's points (``JointTrajectory.sample``),
each with the segment it belongs to."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from hardware.types import CONTACT_SEGMENTS, JointTrajectory, Segment

_CONTACT = frozenset(s.value for s in CONTACT_SEGMENTS)
_PUSH = Segment.PUSH.value


class ServoStream(NamedTuple):
    times: np.ndarray  # (K,) s from the start: period, 2 period, ... (the last at the end)
    q: np.ndarray  # (K, 6) rad
    segments: list[str]  # (K,) the segment each point is heading to ("" if unlabelled)

    def in_contact(self, k: int) -> bool:
        return self.segments[k] in _CONTACT

    def in_push(self, k: int) -> bool:
        return self.segments[k] == _PUSH


def servo_stream(traj: JointTrajectory, period: float) -> ServoStream:
    n = max(int(math.ceil(traj.duration / period - 1e-9)), 0)
    times = np.minimum(np.arange(1, n + 1) * period, traj.duration)
    # The same interpolation as JointTrajectory.sample / segment_at, for every point at once.
    P = traj.positions
    q = np.column_stack([np.interp(times, traj.times, P[:, j]) for j in range(P.shape[1])]) if n else \
        np.zeros((0, P.shape[1]))
    if traj.segments:
        idx = np.minimum(np.searchsorted(traj.times, times), len(traj.segments) - 1)
        segments = [traj.segments[i] for i in idx]
    else:
        segments = [""] * n
    return ServoStream(times, q, segments)
