"""PLAN and EXECUTE: a push goes through the planner to the arm, or (fingertip mode) to the
twin's floating finger.

Both give the state machine the same two calls: ``plan(push) -> PlanResult`` and
``execute(plan) -> dict`` for the record.
"""

from __future__ import annotations

import time

import numpy as np

from hardware.errors import HardwareFault
from policies.push import push_problems
from tso_app.motion.plan import PlanResult


class FingertipExecution:
    """Fingertip mode: the push's contact paths go to the floating finger as they are, after
    the arm-free part of the gate (workspace box, not below the table)."""

    def __init__(self, pusher, workspace_min, workspace_max, fingertip_radius: float):
        self.pusher = pusher
        self.lo = np.asarray(workspace_min, dtype=float)
        self.hi = np.asarray(workspace_max, dtype=float)
        self.radius = fingertip_radius

    def plan(self, push) -> PlanResult:
        t0 = time.perf_counter()
        problems = push_problems(push, self.lo, self.hi, self.radius)
        ms = (time.perf_counter() - t0) * 1e3
        if problems:
            return PlanResult.refused("input", problems, "fingertip", contact_paths=tuple(push.segments), planning_ms=ms)
        return PlanResult(True, "", "", "fingertip", contact_paths=tuple(push.segments), planning_ms=ms)

    def execute(self, plan: PlanResult) -> dict:
        r = self.pusher.execute(plan.contact_paths)
        return {"start_collision": r.start_collision, "stopped_by_force": r.stopped_by_force,
                "max_force": r.max_force, "sim_time": r.sim_time}


class ArmExecution:
    """Arm mode: push -> waypoints -> mink IK -> timed joint trajectory -> safety gate -> robot."""

    def __init__(self, robot, planner, home_joints: np.ndarray):
        self.robot = robot
        self.planner = planner
        self.home_joints = np.asarray(home_joints, dtype=float)

    def plan(self, push) -> PlanResult:
        return self.planner.plan_push(push, self.robot.joint_positions())

    def execute(self, plan: PlanResult) -> dict:
        robot = self.robot
        q_end = robot.execute(plan.trajectory)
        out = {"duration": plan.trajectory.duration, "final_joint_error_deg":
               float(np.degrees(np.abs(q_end - plan.trajectory.positions[-1]).max()))}
        tracking = getattr(robot, "last_tracking", None)
        if tracking:
            out["fingertip_tracking"] = plan.tracking_error(tracking)
        return out

    def go_home(self) -> None:
        """To the observation pose, through the gate; a pose that cannot be reached safely is
        a fault (a person must look)."""
        q = self.robot.joint_positions()
        if np.abs(q - self.home_joints).max() < np.radians(0.05):
            return
        plan = self.planner.plan_joint_move(q, self.home_joints)
        if not plan.ok:
            raise HardwareFault(f"cannot move to the home pose: {plan.reason}")
        self.robot.execute(plan.trajectory)
