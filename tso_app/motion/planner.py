"""Push -> UR5e joint trajectory: tool path, mink IK, time scaling, safety gate.

A plan for a ``Push`` (table frame) is, in order:

  approach  joint-space move from the observation pose ``q_start`` to the fingertip above the
            first contact point at the approach height,
  descend, push, lift, (approach, descend, push, lift for each further contact segment)
            the Cartesian parts of ``waypoints.push_tool_parts``,
  return    joint-space move back to ``q_start``.

Every Cartesian waypoint is solved with mink (``ik.IkSolver``), seeded from the previous
waypoint's solution and pulled lightly toward it, and is refused if its residual exceeds the
IK tolerances (mink itself never reports an unreachable target), if it jumps, or if the arm
changes configuration (elbow / wrist) from the observation pose. The parts are timed by
``timing``, and the whole trajectory then passes the ``gate``. One ``Planner`` owns its IK
solver and its gate, for one arm model on one table pose.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from hardware.liveness import check_in
from hardware.types import JointTrajectory, Segment
from policies.push import Push, push_problems
from tso_app.motion.arm import ArmModel
from tso_app.motion.gate import Gate
from tso_app.motion.ik import IkSolver
from tso_app.motion.plan import PlanResult
from tso_app.motion.settings import PlanningSettings
from tso_app.motion.timing import CARTESIAN_ACC, concatenate, joint_move, time_path
from tso_app.motion.waypoints import ABOVE_CONTACT, ToolPart, fingertip_target, interpolate_line, push_tool_parts, \
    tool_rotation_table


@dataclass
class _Solved:
    """The IK of a plan's Cartesian parts: (label, joints, arc length, speed) per part, the
    base-frame points, joints and labels of every waypoint, and the largest IK residuals."""

    parts: list
    points: list
    q: list
    labels: list
    err_p: float
    err_r: float


def _branch(q: np.ndarray) -> tuple[int, int]:
    """(elbow, wrist) configuration signs; a change means the IK switched solution family."""
    return int(np.sign(math.sin(q[2]))), int(np.sign(math.sin(q[4])))


class Planner:
    def __init__(self, arm: ArmModel, T_base_table: np.ndarray, settings: PlanningSettings) -> None:
        self.arm = arm
        self.settings = settings
        self.gate = Gate(arm, T_base_table, settings.safety)
        self.T_base_table = self.gate.T_base_table
        self.ik = IkSolver(arm)

    def with_kinematics(self, table) -> "Planner":
        """The same planner for an arm with the DH table ``table`` (``hardware.ur5e.dh``): the
        one fitted to the controller at connect. Itself when it already plans with that table."""
        import dataclasses

        if tuple(table) == tuple(self.arm.spec.dh):
            return self
        arm = ArmModel(dataclasses.replace(self.arm.spec, dh=tuple(table)), (self.arm.q_lower, self.arm.q_upper))
        return Planner(arm, self.T_base_table, self.settings)

    # ---- pushes ---------------------------------------------------------------------------
    def plan_push(self, push: Push, q_start: np.ndarray) -> PlanResult:
        """Plan ``push`` from (and back to) the observation pose ``q_start``; gate the result."""
        t0 = time.perf_counter()
        motion = self.settings.motion
        q_start = np.asarray(q_start, dtype=float)
        paths = tuple(push.segments)
        safety = self.settings.safety
        reasons = push_problems(push, safety.workspace_min, safety.workspace_max, self.arm.spec.fingertip_radius)

        def refuse(stage: str, rs: list[str], **kw) -> PlanResult:
            return PlanResult.refused(stage, rs, "arm", contact_paths=paths,
                                      planning_ms=(time.perf_counter() - t0) * 1e3, **kw)

        try:
            tool_parts = push_tool_parts(push.segments, motion)
        except ValueError as e:
            return refuse("input", reasons + [str(e)])

        sol, refusal = self._solve_parts(tool_parts, q_start, first=True)
        if refusal:
            return refuse("ik", reasons + [refusal])
        if reasons:  # input problems, found before any IK could fail
            return refuse("input", reasons)
        t_ik = time.perf_counter()

        timed: list[tuple[str, np.ndarray, np.ndarray]] = []
        timed.append((Segment.APPROACH.value, *joint_move(q_start, sol.parts[0][1][0], self.settings, self.arm)))
        for label, q, s, speed in sol.parts:
            timed.append((label.value, *time_path(q, s, speed, CARTESIAN_ACC, self.settings.safety)))
        timed.append((Segment.RETURN.value, *joint_move(sol.parts[-1][1][-1], q_start, self.settings, self.arm)))
        traj = concatenate(timed)
        extra = dict(waypoints=np.concatenate(sol.points, axis=0), waypoint_q=np.concatenate(sol.q, axis=0),
                     waypoint_segments=sol.labels)
        check_in()  # the gate next: all of the trajectory at once
        gate = self.gate.check(traj)
        info = {"ik_max_position_error_m": sol.err_p, "ik_max_orientation_error_deg": sol.err_r,
                "waypoints": len(sol.labels),
                "ik_ms": (t_ik - t0) * 1e3, "trajectory_ms": (time.perf_counter() - t_ik) * 1e3}
        if gate:
            return refuse("gate", gate, trajectory=traj, info=info, **extra)
        return PlanResult(True, "", "", "arm", traj, paths, (time.perf_counter() - t0) * 1e3, info, **extra)

    def _solve_parts(self, tool_parts, q_start: np.ndarray, *, first: bool) -> tuple["_Solved", str]:
        """IK along the Cartesian parts, each waypoint seeded from (and pulled toward) the last.
        ``first``: the first waypoint is solved too (a push from the observation pose);
        otherwise it is the start ``q_start`` itself (the arm is there). Returns the solved
        parts, or a refusal reason (then the parts are incomplete)."""
        motion, T = self.settings.motion, self.T_base_table
        branch0 = _branch(q_start)
        max_step = self.settings.safety.joints.max_step
        q_prev = q_start
        out = _Solved([], [], [], [], 0.0, 0.0)
        for part in tool_parts:
            qs = []
            q_prev2 = None  # the solution before q_prev on this part
            p_base = (T[:3, :3] @ part.points.T).T + T[:3, 3]
            for k, p in enumerate(part.points):
                check_in()  # the main loop is alive (hardware.liveness): an IK solve per waypoint
                if not first and k == 0:
                    qs.append(q_prev)  # shared with the previous part's last point (or the start)
                    continue
                target = fingertip_target(T, p, motion.tool_yaw)
                # Waypoints along a straight line: the joints move on nearly as they did, so
                # the seed carries on from the last two solutions (fewer IK steps); the
                # posture pull stays on the last solution.
                seed = q_prev if q_prev2 is None else np.clip(2.0 * q_prev - q_prev2, self.arm.q_lower, self.arm.q_upper)
                r = self.ik.solve(target, seed, q_posture=q_prev, position_tolerance=motion.ik_position_tolerance,
                                  orientation_tolerance_deg=motion.ik_orientation_tolerance_deg)
                where = f"{part.segment.value} waypoint ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m (table)"
                if not r.ok:
                    reach = float(np.linalg.norm(target[:3, 3]))
                    return out, (
                        f"IK: {where} not reachable: fingertip error {r.position_error * 1000:.1f} mm / "
                        f"{r.orientation_error_deg:.2f} deg (tolerance {motion.ik_position_tolerance * 1000:.1f} mm / "
                        f"{motion.ik_orientation_tolerance_deg:.1f} deg); target {reach:.3f} m from the base origin")
                jump = float(np.max(np.abs(r.q - q_prev)))
                if not first and jump > max_step:
                    return out, (f"IK: joint jump of {math.degrees(jump):.1f} deg at {where} "
                                 f"(> {math.degrees(max_step):.1f} deg): near a singularity or a branch switch")
                if _branch(r.q) != branch0 and 0 not in branch0:
                    return out, f"IK: arm configuration (elbow/wrist) changed from the observation pose at {where}"
                out.err_p, out.err_r = max(out.err_p, r.position_error), max(out.err_r, r.orientation_error_deg)
                qs.append(r.q)
                q_prev2 = q_prev if k > 0 else None
                q_prev = r.q
                first = False
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p_base, axis=0), axis=1))])
            out.parts.append((part.segment, np.array(qs), s, part.speed))
            out.points.append(p_base)
            out.q.append(np.array(qs))
            out.labels += [part.segment.value] * len(part.points)
        return out, ""

    # ---- the way off a push that a driver's guard ended ----------------------------------------
    def plan_retreat(self, q_now: np.ndarray, q_home: np.ndarray) -> PlanResult:
        """From where an arm stopped mid-push (``q_now``, the fingertip down among the objects):
        straight up to the approach height (as a push's lift, at the push speed), then a joint
        move to ``q_home``; IK as for a push, and the gate."""
        t0 = time.perf_counter()
        motion, T = self.settings.motion, self.T_base_table
        q_now = np.asarray(q_now, dtype=float)
        tip = (np.linalg.inv(T) @ self.arm.fingertip_pose(q_now))[:3, 3]
        above = np.array([tip[0], tip[1], max(motion.approach_height, tip[2] + ABOVE_CONTACT)])
        parts = [ToolPart(Segment.LIFT, interpolate_line(tip, above, motion.waypoint_spacing), motion.push_speed)]
        solved, refusal = self._solve_parts(parts, q_now, first=False)
        if refusal:
            return PlanResult.refused("ik", [refusal], "arm", planning_ms=(time.perf_counter() - t0) * 1e3)
        (label, q, s, speed), = solved.parts
        traj = concatenate([(label.value, *time_path(q, s, speed, CARTESIAN_ACC, self.settings.safety)),
                            (Segment.RETURN.value, *joint_move(q[-1], np.asarray(q_home, float), self.settings, self.arm))])
        gate = self.gate.check(traj)
        ms = (time.perf_counter() - t0) * 1e3
        extra = dict(waypoints=solved.points[0], waypoint_q=q, waypoint_segments=solved.labels)
        if gate:
            return PlanResult.refused("gate", gate, "arm", trajectory=traj, planning_ms=ms, **extra)
        return PlanResult(True, "", "", "arm", traj, planning_ms=ms,
                          info={"ik_max_position_error_m": solved.err_p, "waypoints": len(solved.labels)}, **extra)

    # ---- joint moves ----------------------------------------------------------------------
    def joint_trajectory(self, q_from: np.ndarray, q_to: np.ndarray, segment: Segment = Segment.TRANSFER) -> JointTrajectory:
        """A straight joint-space move, rest to rest, within the limits; NOT gated."""
        t, q = joint_move(np.asarray(q_from, float), np.asarray(q_to, float), self.settings, self.arm)
        return JointTrajectory(t, q, [segment.value] * len(t))

    def plan_joint_move(self, q_from: np.ndarray, q_to: np.ndarray, segment: Segment = Segment.TRANSFER) -> PlanResult:
        """A straight joint-space move through the gate (home, calibration poses)."""
        t0 = time.perf_counter()
        traj = self.joint_trajectory(q_from, q_to, segment)
        reasons = self.gate.check(traj)
        ms = (time.perf_counter() - t0) * 1e3
        if reasons:
            return PlanResult.refused("gate", reasons, "arm", trajectory=traj, planning_ms=ms)
        return PlanResult(True, "", "", "arm", traj, planning_ms=ms)

    # ---- the observation pose ---------------------------------------------------------------
    def observation_pose(self, q_seed: np.ndarray, *, height: float = 0.66) -> np.ndarray:
        """Joints where the wrist camera looks straight down at the table centre from
        ``height`` (its x axis at the tool yaw). Which of the UR5e's IK solutions comes out
        depends on ``q_seed`` (use an elbow-up seed). Raises ValueError if unreachable."""
        from hardware.ur5e.model import T_flange_camera, T_flange_fingertip

        T_table_cam = np.eye(4)
        T_table_cam[:3, :3] = tool_rotation_table(self.settings.motion.tool_yaw)  # camera axes = flange axes
        T_table_cam[:3, 3] = (0.0, 0.0, height)
        spec = self.arm.spec
        T_base_tip = self.T_base_table @ T_table_cam @ np.linalg.inv(T_flange_camera(spec)) @ T_flange_fingertip(spec)
        r = self.ik.solve(T_base_tip, np.asarray(q_seed, float), position_tolerance=1e-4, orientation_tolerance_deg=0.05)
        if not r.ok:
            raise ValueError(f"observation pose not reachable: camera {height} m above the table centre "
                             f"(IK error {r.position_error * 1000:.1f} mm / {r.orientation_error_deg:.2f} deg)")
        return r.q

    def observation_pose_problem(self, q_home: np.ndarray, T_flange_camera: np.ndarray, min_height: float = 0.4,
                                 max_height: float = 0.9, max_offset: float = 0.08) -> str:
        """Why the home pose is no good for observing (empty if fine): the wrist camera must
        look down at the table centre from a sensible height, or the features see the wrong
        thing; and the pose itself must pass the gate."""
        T_table_cam = np.linalg.inv(self.T_base_table) @ self.arm.flange_pose(q_home) @ T_flange_camera
        z_axis = T_table_cam[:3, 2]
        pos = T_table_cam[:3, 3]
        if z_axis[2] > -0.98:
            return f"the wrist camera looks {np.degrees(np.arccos(np.clip(-z_axis[2], -1, 1))):.0f} deg away from straight down"
        height = pos[2]
        if not min_height <= height <= max_height:
            return f"the wrist camera is {height:.2f} m above the table (allowed {min_height}-{max_height} m)"
        hit = pos + z_axis * (height / -z_axis[2])
        if np.linalg.norm(hit[:2]) > max_offset:
            return (f"the wrist camera looks at ({hit[0]:.3f}, {hit[1]:.3f}) m on the table, more than "
                    f"{max_offset * 100:.0f} cm from its centre")
        gate = self.gate.check_configuration(q_home)
        if gate:
            return "the home pose fails the safety gate: " + "; ".join(gate)
        return ""
