"""The safety gate every joint trajectory passes before it is sent to a robot.

``Gate.check(trajectory)`` returns the reasons a trajectory must not run (empty = pass). It
checks, at every trajectory point and at extra points interpolated between them (so that no
joint moves more than ``_CHECK_STEP_RAD`` between two checks):

- the joint-space preconditions every driver checks too (``hardware.preconditions``): finite
  values, joint limits, no jumps between consecutive points, joint speed and acceleration
  limits, at rest at both ends;
- table clearance: every arm and tool collision geom (all ``ur5e_*`` geoms and the fingertip,
  by their real extent: sphere, capsule, cylinder, box) stays ``table_clearance`` above the
  table plane. Exempt while the finger is meant to be near the table (points of the contact
  segments: descend, push, lift): the fingertip and the rod's lowest part (``ur5e_rod_tip``,
  fingertip radius + 1 cm long); they must still not go below the table surface. The base and
  the shoulder are not checked: their height does not depend on the joints;
- workspace: the fingertip centre and the flange origin inside the workspace box (table frame);
- the tool (rod, fingertip, camera and its bracket) against the arm's base, shoulder, upper
  arm and forearm (the wrist links sit behind the flange plane and cannot reach the tool).

The part that needs no arm (a push's contact paths inside the workspace box and not below
the table) is ``policies.push.push_problems``: the planner runs it first, and fingertip mode
(no arm) and the training environment run it alone.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from hardware.preconditions import trajectory_problems
from hardware.types import CONTACT_SEGMENTS, JointTrajectory
from hardware.ur5e.model import BASE_BODY, FINGERTIP_GEOM, LINK_BODIES, ROD_TIP_GEOM, TOOL_GEOMS
from tso_app.motion.arm import ArmModel
from policies.push import SURFACE_TOLERANCE, format_box
from tso_app.motion.settings import SafetyLimits

_CONTACT = frozenset(s.value for s in CONTACT_SEGMENTS)
# Finest joint motion between two collision/clearance checks.
_CHECK_STEP_RAD = math.radians(0.5)
# Minimum distance between tool geoms and the arm links they could reach.
_SELF_CLEARANCE = 0.01
# Numerical slack on the clearance and workspace comparisons: a push at the lowest height
# (fingertip radius) puts the rod above its exempt tip exactly at the clearance, a push to the
# box's edge ends exactly on it, and IK residuals are ~1e-5 m.
_SLACK = 1e-4


class _Geometry:
    """Per-model constants for the vectorised checks."""

    def __init__(self, arm: ArmModel) -> None:
        m = arm.model
        self.clearance_geoms = arm.moving_geoms
        names = [arm.geom_names[g] for g in self.clearance_geoms]
        self.names = names
        self.exempt = np.array([n in (FINGERTIP_GEOM, ROD_TIP_GEOM) for n in names])
        self.types = m.geom_type[self.clearance_geoms].copy()
        self.sizes = m.geom_size[self.clearance_geoms].copy()
        self.tool = np.array([m.geom(n).id for n in TOOL_GEOMS], dtype=int)
        reach = {m.body(b).id for b in (BASE_BODY, *LINK_BODIES[:3])}
        self.links = np.array([g for g in arm.arm_geoms if int(m.geom_bodyid[g]) in reach], dtype=int)


def check_pose(T: np.ndarray, name: str) -> None:
    """A 4x4 rigid transform, or ValueError naming it (the gate never runs on a bad frame)."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"{name} must be a finite 4x4 matrix")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0 or np.abs(T[3] - [0, 0, 0, 1]).max() > 0:
        raise ValueError(f"{name} must be a rigid transform (orthonormal rotation, last row 0 0 0 1)")


def lowest_heights(xpos: np.ndarray, xmat: np.ndarray, types: np.ndarray, sizes: np.ndarray,
                   normal: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Height above the plane (normal, origin) of each geom's lowest point.

    xpos: (..., G, 3), xmat: (..., G, 9) row-major; returns (..., G).
    """
    R = xmat.reshape(*xmat.shape[:-1], 3, 3)
    h = (xpos - origin) @ normal
    proj = np.abs(np.einsum("...ij,i->...j", R, normal))  # |n . axis_j| for the local axes
    r, half = sizes[:, 0], sizes[:, 1]
    nz = proj[..., 2]
    low = np.empty_like(h)
    sphere = types == mujoco.mjtGeom.mjGEOM_SPHERE
    capsule = types == mujoco.mjtGeom.mjGEOM_CAPSULE
    cylinder = types == mujoco.mjtGeom.mjGEOM_CYLINDER
    box = types == mujoco.mjtGeom.mjGEOM_BOX
    low[..., sphere] = h[..., sphere] - r[sphere]
    low[..., capsule] = h[..., capsule] - half[capsule] * nz[..., capsule] - r[capsule]
    low[..., cylinder] = (
        h[..., cylinder] - half[cylinder] * nz[..., cylinder]
        - r[cylinder] * np.sqrt(np.clip(1.0 - nz[..., cylinder] ** 2, 0.0, 1.0))
    )
    low[..., box] = h[..., box] - (proj[..., box, :] * sizes[box]).sum(-1)
    other = ~(sphere | capsule | cylinder | box)
    low[..., other] = h[..., other] - np.linalg.norm(sizes[other], axis=-1)  # conservative
    return low


def densify(traj: JointTrajectory, max_step: float = _CHECK_STEP_RAD) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Points of the trajectory plus interpolated ones so no joint moves > max_step between
    two; returns (times, positions, labels). An inserted point takes the label of the point
    it moves toward."""
    P, t = traj.positions, traj.times
    labels = list(traj.segments) if traj.segments else [""] * len(t)
    if len(t) < 2:
        return t.copy(), P.copy(), labels
    n = np.maximum(1, np.ceil(np.abs(np.diff(P, axis=0)).max(axis=1) / max_step).astype(int))
    seg = np.repeat(np.arange(len(n)), n)  # interval of each new point
    # 1..n[j] within each interval j
    k = np.arange(1, len(seg) + 1) - np.repeat(np.cumsum(n) - n, n) if n.max() > 1 else np.ones(len(n), int)
    a = (k / n[seg])[:, None]
    q = (1 - a) * P[seg] + a * P[seg + 1]
    tt = (1 - a[:, 0]) * t[seg] + a[:, 0] * t[seg + 1]
    lab = [labels[0]] + [labels[i + 1] for i in seg]
    return np.concatenate([t[:1], tt]), np.concatenate([P[:1], q], axis=0), lab


def _where(t: float, label: str) -> str:
    return f"t={t:.2f} s" + (f" ({label})" if label else "")


class Gate:
    """The safety gate for one arm model on one table pose, with one set of limits."""

    def __init__(self, arm: ArmModel, T_base_table: np.ndarray, limits: SafetyLimits) -> None:
        check_pose(T_base_table, "the gate's T_base_table")
        self.arm = arm
        self.T_base_table = np.array(T_base_table, dtype=float)
        self.limits = limits
        self._geo = _Geometry(arm)

    def check(self, traj: JointTrajectory) -> list[str]:
        """Reasons this trajectory must not be executed; an empty list means it passes.
        One reason per kind of violation (the first and worst place, and how many points)."""
        P = np.asarray(traj.positions, dtype=float)
        if P.ndim != 2 or P.shape[1] != self.arm.nq or len(traj.times) == 0:
            return [f"trajectory must be N x {self.arm.nq} joint positions with N >= 1, got {P.shape}"]
        reasons = trajectory_problems(traj, self.limits.joints)
        if reasons and reasons[0].startswith("trajectory has non-finite"):
            return reasons
        return reasons + self.check_geometry(*densify(traj))

    def check_configuration(self, q: np.ndarray) -> list[str]:
        """The static part of the gate for one joint vector (e.g. the home pose)."""
        q = np.asarray(q, dtype=float).reshape(1, -1)
        return self.check(JointTrajectory(np.zeros(1), q, []))

    def check_geometry(self, times: np.ndarray, positions: np.ndarray, labels: list[str]) -> list[str]:
        """Table clearance, workspace box and tool/arm distance at each given joint vector."""
        geo, arm, limits, T_base_table = self._geo, self.arm, self.limits, self.T_base_table
        m, d = arm.model, arm.data
        xpos_all, xmat_all, sites = arm.batch_kinematics(positions)
        xpos, xmat = xpos_all[:, geo.clearance_geoms], xmat_all[:, geo.clearance_geoms]
        tip, flange = sites[:, arm.fingertip_site], sites[:, arm.flange_site]
        tool_x, link_x = xpos_all[:, geo.tool], xpos_all[:, geo.links]

        reasons: list[str] = []
        normal, origin = T_base_table[:3, 2], T_base_table[:3, 3]
        low = lowest_heights(xpos, xmat, geo.types, geo.sizes, normal, origin)
        contact = np.array([lab in _CONTACT for lab in labels])
        need = np.full(low.shape, limits.table_clearance)
        exempt = contact[:, None] & geo.exempt[None, :]
        need[exempt] = -SURFACE_TOLERANCE
        short = low < need - _SLACK
        if short.any():
            i, g = np.unravel_index(int(np.argmin(np.where(short, low - need, np.inf))), low.shape)
            what = "below the table surface" if exempt[i, g] else f"closer than {limits.table_clearance * 1000:.0f} mm to the table"
            reasons.append(
                f"table clearance: {geo.names[g]} {what} (lowest point {low[i, g] * 1000:.1f} mm above it) "
                f"at {_where(times[i], labels[i])} ({int(short.any(axis=1).sum())} points)"
            )

        # Workspace box, table frame.
        R, o = T_base_table[:3, :3], T_base_table[:3, 3]
        lo, hi = limits.box
        for name, pts in (("fingertip", tip), ("flange", flange)):
            p = (pts - o) @ R  # rows: R^T (p - o)
            out = (p < lo - _SLACK) | (p > hi + _SLACK)
            if out.any():
                i = int(np.argwhere(out.any(axis=1))[0, 0])
                reasons.append(
                    f"workspace: {name} at table ({p[i, 0]:.3f}, {p[i, 1]:.3f}, {p[i, 2]:.3f}) m outside the box "
                    f"{format_box(lo, hi)} at {_where(times[i], labels[i])} ({int(out.any(axis=1).sum())} points)"
                )

        # Tool against the links it could reach: a cheap bounding-sphere test, then exact distance.
        # (Squared distances against a hair more than the squared bound: a superset of the
        # pairs within it, and the exact distance decides.)
        rb_t, rb_l = m.geom_rbound[geo.tool], m.geom_rbound[geo.links]
        diff = tool_x[:, :, None, :] - link_x[:, None, :, :]
        dist2 = np.einsum("ntlk,ntlk->ntl", diff, diff)
        reach = (rb_t[:, None] + rb_l[None, :] + _SELF_CLEARANCE) * (1.0 + 1e-9)
        cand = np.argwhere(dist2 < (reach * reach)[None])
        fromto = np.zeros(6)
        worst: tuple[float, int, int, int] | None = None
        for i, a, b in cand:
            d.qpos[:] = positions[i]
            mujoco.mj_kinematics(m, d)
            dd = mujoco.mj_geomDistance(m, d, int(geo.tool[a]), int(geo.links[b]), _SELF_CLEARANCE, fromto)
            if dd < _SELF_CLEARANCE and (worst is None or dd < worst[0]):
                worst = (dd, int(i), int(a), int(b))
        if worst is not None:
            dd, i, a, b = worst
            reasons.append(
                f"self collision: {m.geom(int(geo.tool[a])).name} within {dd * 1000:.0f} mm of "
                f"{m.geom(int(geo.links[b])).name} at {_where(times[i], labels[i])}"
            )
        return reasons
