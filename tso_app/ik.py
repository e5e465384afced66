"""The arm's kinematic model for planning (a compiled standalone UR5e) and mink IK on it.

mink does not fail on an unreachable target: it converges to the closest pose it can. So
``solve_ik`` always returns the measured residual, and ``IkResult.ok`` says whether it is
within the tolerances; callers must refuse a pose that is not ``ok``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import mink
import mujoco
import numpy as np

from hardware.ur5e.model import (
    ARM_GEOM_PREFIX,
    BASE_BODY,
    FINGERTIP_SITE,
    FLANGE_SITE,
    LINK_BODIES,
    ArmSpec,
    standalone_arm_xml,
)


class ArmModel:
    """A compiled UR5e + tool for FK, IK and safety checks (never stepped; no world in it).

    Its base frame is the UR base frame, so every pose here is ``T_base_*``.
    """

    def __init__(self, spec: ArmSpec | None = None) -> None:
        self.spec = spec or ArmSpec()
        self.model = mujoco.MjModel.from_xml_string(standalone_arm_xml(self.spec))
        self.data = mujoco.MjData(self.model)
        self.fingertip_site = self.model.site(FINGERTIP_SITE).id
        self.flange_site = self.model.site(FLANGE_SITE).id
        self.q_lower = self.model.jnt_range[:, 0].copy()
        self.q_upper = self.model.jnt_range[:, 1].copy()
        names = [self.model.geom(i).name for i in range(self.model.ngeom)]
        self.geom_names: tuple[str, ...] = tuple(names)
        self.arm_geoms = np.array(
            [i for i, n in enumerate(names) if n.startswith(ARM_GEOM_PREFIX) or n == "fingertip"], dtype=int
        )
        # Bodies whose height cannot change with q: the base and the shoulder (it only turns
        # about the base's vertical axis). Their geoms sit at the mount's height by design.
        static = {self.model.body(BASE_BODY).id, self.model.body(LINK_BODIES[0]).id}
        self.moving_geoms = np.array(
            [g for g in self.arm_geoms if int(self.model.geom_bodyid[g]) not in static], dtype=int
        )

    @property
    def nq(self) -> int:
        return int(self.model.nq)

    def set_q(self, q: np.ndarray) -> None:
        """Forward kinematics into ``self.data`` (site, geom and body poses)."""
        self.data.qpos[:] = q
        mujoco.mj_kinematics(self.model, self.data)

    def site_pose(self, q: np.ndarray, site: str | int = FINGERTIP_SITE) -> np.ndarray:
        """T_base_site (4x4) at joints q."""
        self.set_q(q)
        sid = site if isinstance(site, int) else self.model.site(site).id
        T = np.eye(4)
        T[:3, :3] = self.data.site_xmat[sid].reshape(3, 3)
        T[:3, 3] = self.data.site_xpos[sid]
        return T

    def fingertip_pose(self, q: np.ndarray) -> np.ndarray:
        return self.site_pose(q, self.fingertip_site)

    def flange_pose(self, q: np.ndarray) -> np.ndarray:
        return self.site_pose(q, self.flange_site)


class IkResult(NamedTuple):
    q: np.ndarray
    position_error: float  # m
    orientation_error_deg: float
    iterations: int
    ok: bool  # both errors within the tolerances asked for


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(position error m, rotation angle deg) between two poses."""
    dp = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    c = (np.trace(T_a[:3, :3].T @ T_b[:3, :3]) - 1.0) / 2.0
    return dp, math.degrees(math.acos(max(-1.0, min(1.0, c))))


class IkSolver:
    """Fingertip-pose IK with mink: a FrameTask on the "fingertip" site, a light PostureTask
    toward a reference posture (the previous waypoint's solution, so consecutive waypoints
    stay on one IK branch), and the joint limits as a ConfigurationLimit; QP solver daqp.
    """

    # Each mink step is a Gauss-Newton step (task gain 1); with dt = 1 the velocity is the
    # step itself and the configuration limit bounds the step to the joint range.
    _DT = 1.0
    # Larger steps are shortened, so a far target is approached along a continuous path
    # instead of jumping to another IK branch.
    _MAX_STEP_RAD = 0.25

    def __init__(
        self,
        arm: ArmModel,
        *,
        posture_cost: float = 1e-3,
        damping: float = 1e-6,
        max_iterations: int = 200,
    ) -> None:
        self.arm = arm
        self.configuration = mink.Configuration(arm.model)
        self.frame_task = mink.FrameTask(
            FINGERTIP_SITE, "site", position_cost=1.0, orientation_cost=0.5, lm_damping=1e-3
        )
        self.posture_task = mink.PostureTask(arm.model, cost=posture_cost)
        self.limits = [mink.ConfigurationLimit(arm.model)]
        self.damping = damping
        self.max_iterations = max_iterations

    def solve(
        self,
        T_base_target: np.ndarray,
        q_seed: np.ndarray,
        *,
        q_posture: np.ndarray | None = None,
        position_tolerance: float = 1e-3,
        orientation_tolerance_deg: float = 1.0,
    ) -> IkResult:
        """Joints that put the fingertip frame at ``T_base_target``, starting from ``q_seed``."""
        cfg = self.configuration
        cfg.update(np.asarray(q_seed, dtype=float).copy())
        self.frame_task.set_target(mink.SE3.from_matrix(T_base_target))
        self.posture_task.set_target(np.asarray(q_seed if q_posture is None else q_posture, dtype=float))
        tasks = [self.frame_task, self.posture_task]
        sid = self.arm.fingertip_site
        # Iterate to well below the tolerance so that the check below is about reachability,
        # not about when we stopped.
        stop_pos, stop_rot = 0.02 * position_tolerance, 0.02 * orientation_tolerance_deg
        it = 0
        dp, dr = _site_error(cfg.data, sid, T_base_target)
        while it < self.max_iterations and (dp > stop_pos or dr > stop_rot):
            v = mink.solve_ik(cfg, tasks, self._DT, "daqp", damping=self.damping, limits=self.limits)
            step = float(np.max(np.abs(v)))
            if step > self._MAX_STEP_RAD:
                v = v * (self._MAX_STEP_RAD / step)
            elif step < 1e-10:
                break  # converged as far as it goes (an unreachable target ends here)
            cfg.integrate_inplace(v, self._DT)
            it += 1
            dp, dr = _site_error(cfg.data, sid, T_base_target)
        ok = dp <= position_tolerance and dr <= orientation_tolerance_deg
        return IkResult(cfg.q, dp, dr, it, ok)


def _site_error(data: mujoco.MjData, sid: int, T_target: np.ndarray) -> tuple[float, float]:
    T = np.eye(4)
    T[:3, :3] = data.site_xmat[sid].reshape(3, 3)
    T[:3, 3] = data.site_xpos[sid]
    return pose_error(T, T_target)
