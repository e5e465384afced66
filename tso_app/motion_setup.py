"""The planner the app calls: motion.plan_push / plan_joint_move + the safety gate, with the
config's limits bound, and results in the shape the state machine records."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hardware.types import JointTrajectory


@dataclass
class PlanResult:
    ok: bool
    reason: str
    trajectory: JointTrajectory | None
    info: dict

    def summary(self) -> dict:
        out = {"ok": self.ok, "reason": self.reason, "mode": "arm"} | self.info
        if self.trajectory is not None:
            out["duration_s"] = round(self.trajectory.duration, 3)
            out["points"] = len(self.trajectory.times)
        return out

    def tracking_error(self, tracking) -> dict:
        """Distance of the measured fingertip (during "push" points) from the planned contact
        line(s): mean and max, metres."""
        pts = np.array([p for (_, p, pushing) in tracking if pushing])
        if not len(pts) or "contact_paths" not in self.info:
            return {}
        best = np.full(len(pts), np.inf)
        for seg in self.info["contact_paths"]:
            seg = np.asarray(seg)
            for a, b in zip(seg[:-1], seg[1:]):
                d = b - a
                L2 = max(float(d @ d), 1e-12)
                t = np.clip((pts - a) @ d / L2, 0, 1)
                best = np.minimum(best, np.linalg.norm(pts - (a + t[:, None] * d), axis=1))
        return {"mean_m": float(best.mean()), "max_m": float(best.max()), "samples": int(len(pts))}


class Planner:
    def __init__(self, arm_model, T_base_table: np.ndarray, planning_cfg):
        self.arm = arm_model
        self.T_base_table = T_base_table
        self.cfg = planning_cfg

    def plan_push(self, push, q_start: np.ndarray) -> PlanResult:
        from tso_app.motion import plan_push

        r = plan_push(push, self.T_base_table, q_start, self.arm, self.cfg)
        paths = [np.asarray(s).round(5).tolist() for s in push.segments]
        if not r:
            return PlanResult(False, str(r), None, {"stage": r.stage, "planning_ms": r.planning_time_s * 1e3,
                                                    "contact_paths": paths})
        return PlanResult(True, "", r.trajectory, {
            "planning_ms": r.planning_time_s * 1e3,
            "ik_max_position_error_m": r.max_position_error,
            "ik_max_orientation_error_deg": r.max_orientation_error_deg,
            "waypoints": len(r.waypoints),
            "contact_paths": paths,
        })

    def plan_joint_move(self, q_from: np.ndarray, q_to: np.ndarray) -> PlanResult:
        from tso_app.motion import plan_joint_move
        from tso_app.safety import check_trajectory

        traj = plan_joint_move(q_from, q_to, self.cfg, arm=self.arm)
        reasons = check_trajectory(traj, self.arm, self.T_base_table, self.cfg.safety)
        if reasons:
            return PlanResult(False, "refused (gate): " + "; ".join(reasons), traj, {})
        return PlanResult(True, "", traj, {})


def make_planner(cfg, T_base_table: np.ndarray | None = None) -> Planner:
    from tso_app.cell import arm_spec
    from tso_app.ik import ArmModel
    from tso_app.motion import PlanningConfig

    pc = PlanningConfig.from_mappings(cfg.motion.model_dump(), cfg.safety.model_dump())
    T = cfg.table.T_base_table if T_base_table is None else T_base_table
    return Planner(ArmModel(arm_spec(cfg)), T, pc)


def observation_pose_problem(planner: Planner, q_home: np.ndarray, T_flange_camera: np.ndarray,
                             min_height: float = 0.4, max_height: float = 0.9, max_offset: float = 0.05) -> str:
    """Why the home pose is no good for observing (empty if fine): the wrist camera must look
    down at the table centre from a sensible height, or the features see the wrong thing."""
    T_table_cam = np.linalg.inv(planner.T_base_table) @ planner.arm.flange_pose(q_home) @ T_flange_camera
    z_axis = T_table_cam[:3, 2]
    pos = T_table_cam[:3, 3]
    if z_axis[2] > -0.98:
        return f"the wrist camera looks {np.degrees(np.arccos(-z_axis[2])):.0f} deg away from straight down"
    height = pos[2]
    if not min_height <= height <= max_height:
        return f"the wrist camera is {height:.2f} m above the table (allowed {min_height}-{max_height} m)"
    hit = pos + z_axis * (height / -z_axis[2])
    if np.linalg.norm(hit[:2]) > max_offset:
        return (f"the wrist camera looks at ({hit[0]:.3f}, {hit[1]:.3f}) m on the table, more than "
                f"{max_offset * 100:.0f} cm from its centre")
    return ""
