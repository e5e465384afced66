"""The one plan result: what a push (or a joint move) became, or why it was refused.

The state machine records ``summary()``; the execution sends ``trajectory`` (arm) or the
contact paths (fingertip mode, where there is no arm to plan for).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hardware.types import JointTrajectory

STAGES = ("", "input", "ik", "gate")  # "" when the plan is ok


@dataclass
class PlanResult:
    """``ok``: the plan may be executed. Otherwise ``reason`` says why not (one line) and
    ``stage`` where it was refused: "input" (the push itself: workspace box, below the table),
    "ik" (unreachable, a jump, a branch switch) or "gate" (the timed trajectory failed the
    safety gate; ``trajectory`` is then the refused one, for the record)."""

    ok: bool
    reason: str
    stage: str
    mode: str  # "arm" or "fingertip"
    trajectory: JointTrajectory | None = None
    contact_paths: tuple[np.ndarray, ...] = ()  # the push's segments, table frame
    planning_ms: float = 0.0
    info: dict = field(default_factory=dict)  # IK errors, waypoint count
    waypoints: np.ndarray | None = None  # M x 3 fingertip targets, base frame
    waypoint_q: np.ndarray | None = None  # M x 6 their IK solutions
    waypoint_segments: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.stage not in STAGES or (self.ok != (self.stage == "")):
            raise ValueError(f"PlanResult: stage {self.stage!r} does not fit ok={self.ok}")

    def __bool__(self) -> bool:
        return self.ok

    @classmethod
    def refused(cls, stage: str, reasons: list[str] | tuple[str, ...], mode: str, **kw) -> "PlanResult":
        return cls(False, f"refused ({stage}): " + "; ".join(reasons), stage, mode, **kw)

    def summary(self) -> dict:
        out = {"ok": self.ok, "reason": self.reason, "mode": self.mode, "planning_ms": round(self.planning_ms, 3)}
        if self.stage:
            out["stage"] = self.stage
        out |= self.info
        if self.contact_paths:
            out["contact_paths"] = [np.asarray(s).round(5).tolist() for s in self.contact_paths]
        if self.trajectory is not None:
            out["duration_s"] = round(self.trajectory.duration, 3)
            out["points"] = len(self.trajectory.times)
        return out

    def tracking_error(self, tracking) -> dict:
        """Distance of the measured fingertip (during "push" points; ``tracking`` holds
        (t, fingertip in the table frame, pushing) samples) from the planned contact
        line(s): mean and max, metres."""
        pts = np.array([p for (_, p, pushing) in tracking if pushing])
        if not len(pts) or not self.contact_paths:
            return {}
        best = np.full(len(pts), np.inf)
        for seg in self.contact_paths:
            seg = np.asarray(seg)
            for a, b in zip(seg[:-1], seg[1:]):
                d = b - a
                L2 = max(float(d @ d), 1e-12)
                t = np.clip((pts - a) @ d / L2, 0, 1)
                best = np.minimum(best, np.linalg.norm(pts - (a + t[:, None] * d), axis=1))
        return {"mean_m": float(best.mean()), "max_m": float(best.max()), "samples": int(len(pts))}
