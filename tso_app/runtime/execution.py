"""PLAN and EXECUTE: a push goes through the planner to the arm, or (fingertip mode) to the
twin's floating finger.

Both give the state machine the same two calls: ``plan(push) -> PlanResult`` and
``execute(plan) -> dict`` for the record.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from hardware.errors import HardwareFault, OutsideSafetyLimits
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


@dataclass(frozen=True)
class FirstMotion:
    """The real cell's first motion of a run: planned with ``planner`` (slower limits) and
    only after ``confirm(what)`` returns (it raises tso_app.runtime.scenarios.OperatorStopped to stop)."""

    planner: object  # tso_app.motion.Planner
    confirm: Callable[[str], None]
    scale: float  # of the configured speeds, for the prompt


class ArmExecution:
    """Arm mode: push -> waypoints -> mink IK -> timed joint trajectory -> safety gate -> robot.

    With ``first_motion``, the run's first motion (the move home, or the first push when the
    arm is home already) is planned slower and waits for a person's confirmation."""

    def __init__(self, robot, planner, home_joints: np.ndarray, first_motion: FirstMotion | None = None):
        self.robot = robot
        self.planner = planner
        self.home_joints = np.asarray(home_joints, dtype=float)
        self.first_motion = first_motion
        self.moved = False
        self.last_retreat = None  # the lift-off trajectory run after the last push's guard stop

    def use_kinematics(self, table) -> None:
        """Plan with the arm's DH table ``table`` from now on (the robot driver's fit of its
        controller, read after connect): the planner, its gate and IK, and the first motion's."""
        import dataclasses

        self.planner = self.planner.with_kinematics(table)
        if self.first_motion is not None:
            self.first_motion = dataclasses.replace(self.first_motion,
                                                    planner=self.first_motion.planner.with_kinematics(table))

    def _planner(self):
        return self.first_motion.planner if self.first_motion is not None and not self.moved else self.planner

    def _move(self, trajectory, what: str) -> np.ndarray:
        if self.first_motion is not None and not self.moved:
            self.first_motion.confirm(f"{what}, at {self.first_motion.scale:.0%} of the configured speeds "
                                      f"({trajectory.duration:.1f} s)")
        q = self.robot.execute(trajectory)
        self.moved = True
        return q

    def plan(self, push) -> PlanResult:
        return self._planner().plan_push(push, self.robot.joint_positions())

    def execute(self, plan: PlanResult) -> dict:
        robot = self.robot
        self.last_retreat = None
        q_end = self._move(plan.trajectory, f"the first push ({len(plan.contact_paths)} contact path(s))")
        out = {"duration": plan.trajectory.duration}
        tracking = getattr(robot, "last_tracking", None)
        if tracking:
            out["fingertip_tracking"] = plan.tracking_error(tracking)
        report = getattr(robot, "last_execution", None)  # the UR5e driver's account of the motion
        if report is not None:
            out["tcp_force_max_n"] = report.max_force
            out["tcp_force_max_pushing_n"] = report.max_contact_force
            out["servo_late_cycles"] = report.late_cycles
        asked = getattr(robot, "last_safety_check", None)  # the controller's own safety limits, before it moved
        if asked is not None:
            out["controller_limits_checked"] = {"waypoints": asked.waypoints, "of": asked.of,
                                                "seconds": round(asked.seconds, 3)}
        watchdog = getattr(robot, "last_watchdog_stop", None)  # the UR5e's RTDE watchdog stopped its script before
        if watchdog is not None:
            out["watchdog_stop"] = {"feed_gap_s": round(watchdog.feed_gap_s, 3), "period_s": watchdog.period_s,
                                    "reason": watchdog.message}
        guard = getattr(robot, "last_guard_stop", None)
        if guard is not None:
            # The driver ended a jammed push and holds the arm among the objects: lift it
            # straight off and go home, as the plan would have; the episode goes on.
            out["guard_stop"] = {"t_s": round(guard.time_s, 3), "force_n": round(guard.force_n, 2),
                                 "guard_n": guard.guard_n, "what": guard.what, "reason": guard.describe()}
            q_end, retreat = self._retreat(q_end, plan.trajectory.positions[-1], guard)
            self.last_retreat = retreat
            out["guard_stop"]["retreat_s"] = round(retreat.duration, 3)
        out["final_joint_error_deg"] = float(np.degrees(np.abs(q_end - plan.trajectory.positions[-1]).max()))
        return out

    def _retreat(self, q_now: np.ndarray, q_home: np.ndarray, guard):
        """Up from where a guard stopped the push, then home: (final joints, the trajectory
        run). Anything in the way of that is a fault (the arm stays where it is, held, for a
        person to look)."""
        retreat = self._planner().plan_retreat(q_now, q_home)
        if not retreat.ok:
            raise HardwareFault(f"{guard.describe()}; cannot lift off from there: {retreat.reason}")
        try:
            q = self.robot.execute(retreat.trajectory)
        except OutsideSafetyLimits as e:  # held among the objects: a fault, not a refused plan
            raise HardwareFault(f"{guard.describe()}; cannot lift off from there: {e}") from None
        again = getattr(self.robot, "last_guard_stop", None)
        if again is not None:  # a lift has no push segment: a driver that guards it is wrong
            raise HardwareFault(f"{guard.describe()}; the lift off was stopped too: {again.describe()}")
        return q, retreat.trajectory

    def go_home(self) -> None:
        """To the observation pose, through the gate; a pose that cannot be reached safely is
        a fault (a person must look)."""
        q = self.robot.joint_positions()
        if np.abs(q - self.home_joints).max() < np.radians(0.05):
            return
        plan = self._planner().plan_joint_move(q, self.home_joints)
        if not plan.ok:
            raise HardwareFault(f"cannot move to the home pose: {plan.reason}")
        self._move(plan.trajectory, "the move to the observation pose")
