"""The push a primitive asks for, or the reason it cannot be done.

Coordinates are in the TABLE frame (origin at the centre of the table surface, z up), metres.
A ``Push`` is pure geometry; turning it into arm motion (approach, waypoints, IK, safety gate)
is the motion planner's job.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Push:
    """A push: one or more fingertip contact paths, the finger lifting between them.

    primitive: "push_target" | "push_obstacle" | "slide"
    action:    (theta, d) for push_target, (theta,) for push_obstacle, () for slide
    segments:  each a K x 3 array of fingertip-centre points, table frame, z = height of the
               fingertip centre above the table surface; the finger moves along each segment
               in order and lifts between segments.
    """

    primitive: str
    action: tuple[float, ...]
    segments: tuple[np.ndarray, ...]

    def __post_init__(self) -> None:
        if not self.segments:
            raise ValueError("Push needs at least one segment")
        segs = []
        for i, s in enumerate(self.segments):
            a = np.asarray(s, dtype=float)
            if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 2:
                raise ValueError(f"Push segment {i} must be K x 3 with K >= 2, got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"Push segment {i} has non-finite points")
            a = a.copy()
            a.setflags(write=False)
            segs.append(a)
        object.__setattr__(self, "segments", tuple(segs))
        object.__setattr__(self, "action", tuple(float(v) for v in self.action))

    @property
    def p1(self) -> np.ndarray:
        """First contact point (xy) of the first segment: where the finger comes down."""
        return self.segments[0][0, :2].copy()

    @property
    def p2(self) -> np.ndarray:
        """Last point (xy) of the first segment."""
        return self.segments[0][-1, :2].copy()

    @property
    def height(self) -> float:
        """Fingertip-centre height of the first segment's first point above the table."""
        return float(self.segments[0][0, 2])


@dataclass(frozen=True)
class Invalid:
    """A primitive that cannot (or should not) be executed in this observation."""

    primitive: str
    reason: str

    def __bool__(self) -> bool:  # `if result:` reads as "is there a push"
        return False


# How far a fingertip pushing along the table may be measured below its surface, m.
SURFACE_TOLERANCE = 0.0005


def format_box(lo, hi) -> str:
    return "[" + ", ".join(f"{a:.3f}..{b:.3f}" for a, b in zip(lo, hi)) + "] m"


def push_problems(push: Push, workspace_min, workspace_max, fingertip_radius: float) -> list[str]:
    """Why a push's contact paths (table frame) must not be executed: a point outside the
    workspace box [workspace_min, workspace_max], or the fingertip below the table surface.
    Empty: fine. Used by the arm's planner (before IK) and by fingertip mode (no arm)."""
    lo, hi = np.asarray(workspace_min, dtype=float), np.asarray(workspace_max, dtype=float)
    pts = np.concatenate(push.segments, axis=0)
    reasons = []
    if np.any(pts[:, 2] - fingertip_radius < -SURFACE_TOLERANCE):
        z = float(pts[:, 2].min())
        reasons.append(
            f"push below the table: fingertip centre at z = {z * 1000:.1f} mm, its bottom "
            f"{(z - fingertip_radius) * 1000:.1f} mm below the table surface"
        )
    out = np.any((pts < lo) | (pts > hi), axis=1)
    if out.any():
        p = pts[int(np.argmax(out))]
        reasons.append(f"workspace: push point ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m (table) outside the box "
                       f"{format_box(lo, hi)}")
    return reasons
