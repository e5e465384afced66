"""Fingertip-pose IK with mink on the planning model.

mink does not fail on an unreachable target: it converges to the closest pose it can. So
``IkSolver.solve`` always returns the measured residual, and ``IkResult.ok`` says whether it
is within the tolerances; callers must refuse a pose that is not ``ok``.
"""

from __future__ import annotations

import math
from ctypes import c_int
from typing import NamedTuple

import daqp
import mink
import mujoco
import numpy as np

from hardware.ur5e.model import FINGERTIP_SITE
from tso_app.motion.arm import ArmModel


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
        self._bounds: tuple[np.ndarray, np.ndarray] | None = None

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
        p_target = np.array(T_base_target[:3, 3], dtype=float)
        R_target = np.array(T_base_target[:3, :3], dtype=float)
        # Iterate to well below the tolerance so that the check below is about reachability,
        # not about when we stopped.
        stop_pos, stop_rot = 0.02 * position_tolerance, 0.02 * orientation_tolerance_deg
        it = 0
        dp, dr = _site_error(cfg.data, sid, p_target, R_target)
        while it < self.max_iterations and (dp > stop_pos or dr > stop_rot):
            v = self._step(cfg, tasks)
            step = float(np.max(np.abs(v)))
            if step > self._MAX_STEP_RAD:
                v = v * (self._MAX_STEP_RAD / step)
            elif step < 1e-10:
                break  # converged as far as it goes (an unreachable target ends here)
            cfg.integrate_inplace(v, self._DT)
            it += 1
            dp, dr = _site_error(cfg.data, sid, p_target, R_target)
        ok = dp <= position_tolerance and dr <= orientation_tolerance_deg
        return IkResult(cfg.q, dp, dr, it, ok)

    def _step(self, cfg: mink.Configuration, tasks: list) -> np.ndarray:
        """One velocity of ``mink.solve_ik(cfg, tasks, dt, "daqp", damping, limits)``: the same
        QP (mink.build_ik) handed to DAQP the way qpsolvers hands it, without the wrappers
        around it (a third of the time of a step)."""
        problem = mink.build_ik(cfg, tasks, self._DT, self.damping, self.limits)
        G, h = problem.G, problem.h
        if G is None or problem.A is not None or problem.lb is not None or problem.ub is not None:
            return mink.solve_ik(cfg, tasks, self._DT, "daqp", damping=self.damping, limits=self.limits)
        m = G.shape[0]
        if self._bounds is None or self._bounds[0].size != m:
            self._bounds = (np.full(m, -1e30), np.zeros(m, dtype=c_int))
        blower, sense = self._bounds
        x, _, exitflag, _ = daqp.solve(problem.P, problem.q, G, h, blower.copy(), sense.copy(), primal_start=None)
        if exitflag <= 0:
            raise mink.NoSolutionFound("daqp")
        return x / self._DT


def _site_error(data: mujoco.MjData, sid: int, p_target: np.ndarray, R_target: np.ndarray) -> tuple[float, float]:
    """pose_error between the site and the target (position, rotation), from the site's pose."""
    dp = float(np.linalg.norm(data.site_xpos[sid] - p_target))
    c = (np.trace(data.site_xmat[sid].reshape(3, 3).T @ R_target) - 1.0) / 2.0
    return dp, math.degrees(math.acos(max(-1.0, min(1.0, c))))
