"""The safety gate every joint trajectory passes before it is sent to a robot.

``check_trajectory`` returns the reasons a trajectory must not run (empty = pass). It checks,
at every trajectory point and at extra points interpolated between them (so that no joint
moves more than ``_CHECK_STEP_RAD`` between two checks):

- joint limits of the arm model;
- joint speed and acceleration limits (finite differences of the points; the trajectory must
  start and end at rest);
- joint jumps between consecutive points (more than ``max_joint_step_deg``);
- table clearance: every arm and tool collision geom (all ``ur5e_*`` geoms and the fingertip,
  by their real extent: sphere, capsule, cylinder, box) stays ``table_clearance`` above the
  table plane. Exempt while the finger is meant to be near the table (points labelled
  "descend", "push" or "lift"): the fingertip and the rod's lowest part (``ur5e_rod_tip``,
  fingertip radius + 1 cm long); they must still not go below the table surface. The base and
  the shoulder are not checked: their height does not depend on the joints;
- workspace: the fingertip centre and the flange origin inside the workspace box (table frame);
- the tool (rod, fingertip, camera and its bracket) against the arm's base, shoulder, upper
  arm and forearm (the wrist links sit behind the flange plane and cannot reach the tool).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping

import mujoco
import numpy as np

from hardware.types import JointTrajectory
from hardware.ur5e.dh import JOINT_NAMES
from hardware.ur5e.model import BASE_BODY, FINGERTIP_GEOM, LINK_BODIES, ROD_TIP_GEOM, TOOL_GEOMS
from tso_app.ik import ArmModel

# Labels of the points where the finger is meant to be at or near the table.
CONTACT_SEGMENTS = frozenset({"descend", "push", "lift"})
# Finest joint motion between two collision/clearance checks.
_CHECK_STEP_RAD = math.radians(0.5)
# Minimum distance between tool geoms and the arm links they could reach.
_SELF_CLEARANCE = 0.01
# Numerical slack on the clearance and workspace comparisons: a push at the lowest height
# (fingertip radius) puts the rod above its exempt tip exactly at the clearance, a push to the
# box's edge ends exactly on it, and IK residuals are ~1e-5 m.
_SLACK = 1e-4


@dataclass(frozen=True)
class SafetyLimits:
    """The [safety] section of the config, in its own units (metres, degrees)."""

    workspace_min: tuple[float, float, float] = (-0.30, -0.30, -0.001)
    workspace_max: tuple[float, float, float] = (0.30, 0.30, 0.80)
    table_clearance: float = 0.02
    max_joint_speed_deg_s: float = 60.0
    max_joint_acc_deg_s2: float = 120.0
    max_joint_step_deg: float = 10.0
    contact_force_limit: float = 12.0  # used by the robots (twin / real), not by this gate
    # How far a fingertip pushing along the table may be measured below its surface.
    surface_tolerance: float = 0.0005

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> "SafetyLimits":
        """From a dict with config.toml's [safety] keys (unknown keys are ignored here; the
        config schema is the place that refuses typos)."""
        names = {f.name for f in fields(cls)}
        kw = {k: v for k, v in values.items() if k in names}
        for k in ("workspace_min", "workspace_max"):
            if k in kw:
                kw[k] = tuple(float(x) for x in kw[k])
        return cls(**kw)

    @property
    def max_joint_speed(self) -> float:
        return math.radians(self.max_joint_speed_deg_s)

    @property
    def max_joint_acc(self) -> float:
        return math.radians(self.max_joint_acc_deg_s2)


class _Geometry:
    """Per-model constants for the vectorised checks, cached on the ArmModel."""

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


def _geometry(arm: ArmModel) -> _Geometry:
    g = getattr(arm, "_safety_geometry", None)
    if g is None:
        g = _Geometry(arm)
        arm._safety_geometry = g  # type: ignore[attr-defined]
    return g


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
    k = np.concatenate([np.arange(1, c + 1) for c in n]) if n.max() > 1 else np.ones(len(n), int)
    a = (k / n[seg])[:, None]
    q = (1 - a) * P[seg] + a * P[seg + 1]
    tt = (1 - a[:, 0]) * t[seg] + a[:, 0] * t[seg + 1]
    lab = [labels[0]] + [labels[i + 1] for i in seg]
    return np.concatenate([t[:1], tt]), np.concatenate([P[:1], q], axis=0), lab


def format_box(lo: np.ndarray, hi: np.ndarray) -> str:
    return "[" + ", ".join(f"{a:.3f}..{b:.3f}" for a, b in zip(lo, hi)) + "] m"


def _where(t: float, label: str) -> str:
    return f"t={t:.2f} s" + (f" ({label})" if label else "")


def check_trajectory(
    traj: JointTrajectory,
    arm: ArmModel,
    T_base_table: np.ndarray,
    limits: SafetyLimits,
) -> list[str]:
    """Reasons this trajectory must not be executed; an empty list means it passes.

    One reason per kind of violation (the first and worst place, and how many points).
    """
    reasons: list[str] = []
    P, t = np.asarray(traj.positions, dtype=float), np.asarray(traj.times, dtype=float)
    labels = traj.segments or [""] * len(t)
    if P.ndim != 2 or P.shape[1] != arm.nq or len(t) == 0:
        return [f"trajectory must be N x {arm.nq} joint positions with N >= 1, got {P.shape}"]
    if not np.all(np.isfinite(P)) or not np.all(np.isfinite(t)):
        return ["trajectory has non-finite joint positions or times"]

    # Joint limits.
    bad = (P < arm.q_lower - 1e-9) | (P > arm.q_upper + 1e-9)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        reasons.append(
            f"joint limit: {JOINT_NAMES[j]} at {math.degrees(P[i, j]):.1f} deg outside "
            f"[{math.degrees(arm.q_lower[j]):.0f}, {math.degrees(arm.q_upper[j]):.0f}] at {_where(t[i], labels[i])}"
        )

    if len(t) >= 2:
        dq = np.diff(P, axis=0)
        dt = np.diff(t)
        # Jumps.
        step = np.abs(dq).max(axis=1)
        lim = math.radians(limits.max_joint_step_deg)
        if (step > lim).any():
            i = int(np.argmax(step))
            reasons.append(
                f"joint jump: {math.degrees(step[i]):.1f} deg between consecutive points > "
                f"{limits.max_joint_step_deg:.1f} deg at {_where(t[i + 1], labels[i + 1])} "
                f"({int((step > lim).sum())} points)"
            )
        # Speeds.
        v = dq / dt[:, None]
        vmax = limits.max_joint_speed * (1 + 1e-6)
        if (np.abs(v) > vmax).any():
            i, j = np.unravel_index(int(np.argmax(np.abs(v))), v.shape)
            reasons.append(
                f"joint speed: {JOINT_NAMES[j]} {math.degrees(abs(v[i, j])):.1f} deg/s > "
                f"{limits.max_joint_speed_deg_s:.1f} deg/s at {_where(t[i + 1], labels[i + 1])}"
            )
        # Accelerations, including from rest at the start and to rest at the end.
        amax = limits.max_joint_acc * (1 + 1e-6)
        acc = []
        if len(v) >= 2:
            acc.append(np.diff(v, axis=0) / (0.5 * (dt[1:] + dt[:-1]))[:, None])
        acc.append(v[:1] / dt[:1, None])
        acc.append(v[-1:] / dt[-1:, None])
        a = np.abs(np.concatenate(acc, axis=0))
        if (a > amax).any():
            i, j = np.unravel_index(int(np.argmax(a)), a.shape)
            reasons.append(
                f"joint acceleration: {JOINT_NAMES[j]} {math.degrees(a[i, j]):.0f} deg/s^2 > "
                f"{limits.max_joint_acc_deg_s2:.0f} deg/s^2 (or not at rest at the ends)"
            )

    reasons += check_geometry(*densify(traj), arm, T_base_table, limits)
    return reasons


def check_geometry(
    times: np.ndarray,
    positions: np.ndarray,
    labels: list[str],
    arm: ArmModel,
    T_base_table: np.ndarray,
    limits: SafetyLimits,
) -> list[str]:
    """Table clearance, workspace box and tool/arm distance at each given joint vector."""
    geo = _geometry(arm)
    m, d = arm.model, arm.data
    n = len(times)
    xpos_all = np.empty((n, m.ngeom, 3))
    xmat_all = np.empty((n, m.ngeom, 9))
    sites = np.empty((n, m.nsite, 3))
    for i in range(n):
        d.qpos[:] = positions[i]
        mujoco.mj_kinematics(m, d)
        xpos_all[i] = d.geom_xpos
        xmat_all[i] = d.geom_xmat
        sites[i] = d.site_xpos
    xpos, xmat = xpos_all[:, geo.clearance_geoms], xmat_all[:, geo.clearance_geoms]
    tip, flange = sites[:, arm.fingertip_site], sites[:, arm.flange_site]
    tool_x, link_x = xpos_all[:, geo.tool], xpos_all[:, geo.links]

    reasons: list[str] = []
    normal, origin = T_base_table[:3, 2], T_base_table[:3, 3]
    low = lowest_heights(xpos, xmat, geo.types, geo.sizes, normal, origin)
    contact = np.array([lab in CONTACT_SEGMENTS for lab in labels])
    need = np.full(low.shape, limits.table_clearance)
    exempt = contact[:, None] & geo.exempt[None, :]
    need[exempt] = -limits.surface_tolerance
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
    lo, hi = np.array(limits.workspace_min), np.array(limits.workspace_max)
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
    rb_t, rb_l = m.geom_rbound[geo.tool], m.geom_rbound[geo.links]
    dist = np.linalg.norm(tool_x[:, :, None, :] - link_x[:, None, :, :], axis=-1)
    cand = np.argwhere(dist < rb_t[None, :, None] + rb_l[None, None, :] + _SELF_CLEARANCE)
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


def check_configuration(q: np.ndarray, arm: ArmModel, T_base_table: np.ndarray, limits: SafetyLimits) -> list[str]:
    """The static part of the gate for one joint vector (e.g. the home pose)."""
    q = np.asarray(q, dtype=float)
    reasons = []
    if np.any(q < arm.q_lower) or np.any(q > arm.q_upper):
        reasons.append("joint limit: configuration outside the joint range")
    return reasons + check_geometry(np.zeros(1), q[None, :], [""], arm, T_base_table, limits)
