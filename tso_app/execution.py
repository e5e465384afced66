"""EXECUTE: a push goes to the fingertip (fingertip mode) or through the planner to the arm.

Both give the state machine the same two calls: plan(push) -> a plan with ok / reason /
summary(), and execute(plan) -> a dict for the record.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class FingertipPlan:
    ok: bool
    reason: str
    segments: tuple

    def summary(self) -> dict:
        return {"ok": self.ok, "reason": self.reason, "mode": "fingertip",
                "segments": [np.asarray(s).round(4).tolist() for s in self.segments]}


class FingertipExecution:
    """Fingertip mode: the push path goes to the floating finger as it is."""

    def __init__(self, pusher, workspace_min, workspace_max, fingertip_radius: float):
        self.pusher = pusher
        self.lo = np.asarray(workspace_min, dtype=float)
        self.hi = np.asarray(workspace_max, dtype=float)
        self.radius = fingertip_radius

    def plan(self, push) -> FingertipPlan:
        for seg in push.segments:
            if np.any(seg[:, 2] < self.radius - 1e-6):
                return FingertipPlan(False, f"push height {seg[:, 2].min() * 1000:.1f} mm is below the fingertip radius "
                                     f"({self.radius * 1000:.1f} mm): the finger would hit the table", push.segments)
            out = np.any((seg < self.lo) | (seg > self.hi), axis=1)
            if out.any():
                p = seg[int(np.argmax(out))]
                return FingertipPlan(False, f"point ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m leaves the workspace box",
                                     push.segments)
        return FingertipPlan(True, "", push.segments)

    def execute(self, plan: FingertipPlan) -> dict:
        r = self.pusher.execute(plan.segments)
        return {"start_collision": r.start_collision, "stopped_by_force": r.stopped_by_force,
                "max_force": r.max_force, "sim_time": r.sim_time}


class ArmExecution:
    """Arm mode: push -> waypoints -> mink IK -> timed joint trajectory -> safety gate -> robot."""

    def __init__(self, robot, planner):
        self.robot = robot
        self.planner = planner

    def plan(self, push):
        return self.planner.plan_push(push, self.robot.joint_positions())

    def execute(self, plan) -> dict:
        robot = self.robot
        q_end = robot.execute(plan.trajectory)
        out = {"duration": plan.trajectory.duration, "final_joint_error_deg":
               float(np.degrees(np.abs(q_end - plan.trajectory.positions[-1]).max()))}
        tracking = getattr(robot, "last_tracking", None)
        if tracking:
            out["fingertip_tracking"] = plan.tracking_error(tracking)
        return out

    def go_home(self, q_home: np.ndarray) -> None:
        q = self.robot.joint_positions()
        if np.abs(q - q_home).max() < np.radians(0.05):
            return
        plan = self.planner.plan_joint_move(q, q_home)
        if not plan.ok:
            from hardware.errors import HardwareFault

            raise HardwareFault(f"cannot move to the home pose: {plan.reason}")
        self.robot.execute(plan.trajectory)
