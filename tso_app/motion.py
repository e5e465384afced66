"""Push -> UR5e joint trajectory: base-frame fingertip waypoints, mink IK, time scaling, gate.

A plan for a ``Push`` (table frame) is, in order:

  approach  joint-space move from the observation pose ``q_start`` to the fingertip above the
            first contact point at the approach height,
  descend   straight down to the first contact point,
  push      along the contact path at its height, interpolated every ``waypoint_spacing``,
  lift      straight up to the approach height,
  (approach straight across at the approach height to above the next segment, descend, push,
            lift, for each further segment),
  return    joint-space move back to ``q_start``.

Every Cartesian waypoint is solved with mink (``tso_app.ik``), seeded from the previous
waypoint's solution and pulled lightly toward it, and is refused if its residual exceeds the
IK tolerances (mink itself never reports an unreachable target) or if it jumps. Each part is
time-scaled on its own with a trapezoidal profile (at rest at both ends) so that the tool's
Cartesian speed stays at most the push speed (descend, push, lift: the finger is among the
objects) or the transfer speed (elsewhere), and no joint exceeds ``_LIMIT_MARGIN`` times the
safety speed and acceleration limits. The result then passes through the safety gate.

The tool points straight down (along -z of the table) with a fixed yaw about the vertical,
``motion.tool_yaw_deg``. Why fixed rather than turned with the push direction: the flange and
camera are at least the rod length (0.15 m) above the fingertip, far above the objects
(<= 0.04 m tall), so the push direction never brings them near the clutter; a fixed yaw keeps
wrist 3 near its home angle (no 180 deg wrist turns between pushes in opposite directions)
and the camera in the same orientation as at the observation pose.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields
from typing import Any, Mapping

import numpy as np

from hardware.types import JointTrajectory
from policies.push import Push
from tso_app.ik import ArmModel, IkSolver
from tso_app.safety import SafetyLimits, check_trajectory, format_box

# Plan at this fraction of the safety gate's joint speed/acceleration limits, so that
# rounding and the corners of the interpolated joint path never trip the gate.
_LIMIT_MARGIN = 0.9
CONTACT_SEGMENTS = ("descend", "push", "lift")


@dataclass(frozen=True)
class MotionLimits:
    """The [motion] section of the config, in its own units (metres, seconds, degrees)."""

    push_speed: float = 0.1
    transfer_speed: float = 0.25
    approach_height: float = 0.06
    waypoint_spacing: float = 0.01
    ik_position_tolerance: float = 0.001
    ik_orientation_tolerance_deg: float = 1.0
    tool_yaw_deg: float = 0.0
    # Not in config.toml (yet); sensible fixed values.
    cartesian_acc: float = 0.5  # m/s^2, tool acceleration along a Cartesian segment
    sample_dt: float = 0.02  # s between trajectory points (the robot interpolates linearly)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> "MotionLimits":
        names = {f.name for f in fields(cls)}
        return cls(**{k: float(v) for k, v in values.items() if k in names})


@dataclass(frozen=True)
class PlanningConfig:
    motion: MotionLimits = field(default_factory=MotionLimits)
    safety: SafetyLimits = field(default_factory=SafetyLimits)

    @classmethod
    def from_mappings(cls, motion: Mapping[str, Any], safety: Mapping[str, Any]) -> "PlanningConfig":
        """From the config's [motion] and [safety] sections as dicts (e.g. pydantic model_dump())."""
        return cls(MotionLimits.from_mapping(motion), SafetyLimits.from_mapping(safety))


@dataclass
class Plan:
    """A gated, timed joint trajectory for one push."""

    push: Push
    trajectory: JointTrajectory
    waypoints: np.ndarray  # M x 3 fingertip targets, base frame (Cartesian parts only)
    waypoint_q: np.ndarray  # M x 6 their IK solutions
    waypoint_segments: list[str]
    max_position_error: float  # m, over all IK waypoints
    max_orientation_error_deg: float
    planning_time_s: float

    def __bool__(self) -> bool:
        return True


@dataclass
class Refusal:
    """Why a push cannot be executed. ``stage``: "input", "ik" or "gate"."""

    reasons: tuple[str, ...]
    stage: str
    trajectory: JointTrajectory | None = None
    planning_time_s: float = 0.0

    def __bool__(self) -> bool:
        return False

    def __str__(self) -> str:
        return f"refused ({self.stage}): " + "; ".join(self.reasons)


# --------------------------------------------------------------------------- geometry

def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def tool_rotation_table(tool_yaw_deg: float) -> np.ndarray:
    """R_table_tool: tool z straight down (-z of the table), tool x at the yaw about z."""
    return _rz(math.radians(tool_yaw_deg)) @ np.diag([1.0, -1.0, -1.0])


def fingertip_target(T_base_table: np.ndarray, p_table: np.ndarray, tool_yaw_deg: float) -> np.ndarray:
    """T_base_fingertip for a fingertip-centre point in the table frame."""
    T = np.eye(4)
    T[:3, :3] = tool_rotation_table(tool_yaw_deg)
    T[:3, 3] = p_table
    return T_base_table @ T


def interpolate_line(a: np.ndarray, b: np.ndarray, spacing: float) -> np.ndarray:
    """Points from a to b (both included) at most ``spacing`` apart."""
    n = max(1, int(math.ceil(float(np.linalg.norm(b - a)) / spacing - 1e-9)))
    return a + np.linspace(0.0, 1.0, n + 1)[:, None] * (b - a)


def interpolate_polyline(points: np.ndarray, spacing: float) -> np.ndarray:
    """Each edge interpolated at most ``spacing`` apart; repeated points are dropped (a
    zero-length edge would give the joint path two knots at one path position)."""
    out = [points[:1]]
    for a, b in zip(points[:-1], points[1:]):
        if np.linalg.norm(b - a) > 1e-9:
            out.append(interpolate_line(a, b, spacing)[1:])
    return np.concatenate(out, axis=0)


# --------------------------------------------------------------------------- time scaling

def _trapezoid_times(length: float, v_max: float, a_max: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample times and path positions s(t) of a rest-to-rest trapezoid over [0, length]."""
    if length <= 0.0:
        return np.zeros(1), np.zeros(1)
    t_acc = v_max / a_max
    if a_max * t_acc**2 >= length:  # triangle: never reaches v_max
        t_acc = math.sqrt(length / a_max)
        v_max = a_max * t_acc
        t_flat = 0.0
    else:
        t_flat = (length - a_max * t_acc**2) / v_max
    total = 2.0 * t_acc + t_flat
    n = max(2, int(math.ceil(total / dt)))
    t = np.linspace(0.0, total, n + 1)
    s = np.where(
        t < t_acc,
        0.5 * a_max * t**2,
        np.where(
            t < t_acc + t_flat,
            0.5 * a_max * t_acc**2 + v_max * (t - t_acc),
            length - 0.5 * a_max * np.clip(total - t, 0.0, None) ** 2,
        ),
    )
    s[-1] = length
    return t, s


class JointPath:
    """A C1 joint path through waypoints: cubic Hermite in the path parameter s.

    Tangents are the three-point finite differences (one-sided at the ends), so the path
    passes through every IK solution with no velocity jump at the waypoints. A plain
    piecewise-linear path would have a corner (an unbounded acceleration) at each one.
    """

    def __init__(self, s: np.ndarray, q: np.ndarray) -> None:
        self.s, self.q = np.asarray(s, float), np.asarray(q, float)
        h = np.diff(self.s)
        d = np.diff(self.q, axis=0) / h[:, None]
        m = np.empty_like(self.q)
        m[0], m[-1] = d[0], d[-1]
        if len(h) > 1:
            m[1:-1] = (h[1:, None] * d[:-1] + h[:-1, None] * d[1:]) / (h[:-1] + h[1:])[:, None]
        self.h, self.m = h, m

    def __call__(self, s: np.ndarray) -> np.ndarray:
        s = np.clip(np.asarray(s, float), self.s[0], self.s[-1])
        k = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.h) - 1)
        h = self.h[k][:, None]
        u = ((s - self.s[k]) / self.h[k])[:, None]
        u2, u3 = u * u, u * u * u
        return (
            (2 * u3 - 3 * u2 + 1) * self.q[k] + (u3 - 2 * u2 + u) * h * self.m[k]
            + (-2 * u3 + 3 * u2) * self.q[k + 1] + (u3 - u2) * h * self.m[k + 1]
        )

    def max_slope(self) -> float:
        """max_j |dq_j/ds| over the path (sampled finely within each piece)."""
        u = np.linspace(0.0, 1.0, 9)
        k = np.repeat(np.arange(len(self.h)), len(u))
        uu = np.tile(u, len(self.h))[:, None]
        h = self.h[k][:, None]
        dq = self.q[k + 1] - self.q[k]
        deriv = (
            (6 * uu**2 - 6 * uu) * dq / h + (3 * uu**2 - 4 * uu + 1) * self.m[k] + (3 * uu**2 - 2 * uu) * self.m[k + 1]
        )
        return float(np.max(np.abs(deriv)))

    def max_curvature(self) -> float:
        """max_j |d2q_j/ds2| (linear within a piece, so the piece ends bound it)."""
        h = self.h[:, None]
        dq = np.diff(self.q, axis=0)
        a0 = 6 * dq / h**2 - (4 * self.m[:-1] + 2 * self.m[1:]) / h
        a1 = -6 * dq / h**2 + (2 * self.m[:-1] + 4 * self.m[1:]) / h
        return float(max(np.max(np.abs(a0)), np.max(np.abs(a1))))


def _time_path(
    q: np.ndarray,
    s: np.ndarray,
    tool_speed_per_s: float,
    tool_acc_per_s: float,
    cfg: PlanningConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Time-scale the joint path through q (K x 6) at path positions s, rest to rest.

    ``tool_speed_per_s`` / ``tool_acc_per_s`` bound ds/dt and d2s/dt2 (the tool's Cartesian
    limits). The joint limits bound them further: qdot = q' sdot and
    qddot = q'' sdot^2 + q' sddot, so with half of the acceleration budget for each term,
    sdot <= sqrt(a/2 / max|q''|) and sddot <= a/2 / max|q'|.
    """
    if len(s) < 2 or s[-1] <= 0.0:
        return np.zeros(1), q[:1].copy()
    path = JointPath(s, q)
    slope, curv = path.max_slope(), path.max_curvature()
    v_lim = _LIMIT_MARGIN * cfg.safety.max_joint_speed
    a_lim = _LIMIT_MARGIN * cfg.safety.max_joint_acc
    v, a = tool_speed_per_s, tool_acc_per_s
    if slope > 0.0:
        v = min(v, v_lim / slope)
    if curv > 1e-9:
        v = min(v, math.sqrt(0.5 * a_lim / curv))
        a = min(a, 0.5 * a_lim / max(slope, 1e-12))
    elif slope > 0.0:
        a = min(a, a_lim / slope)
    t, ss = _trapezoid_times(float(s[-1]), v, a, cfg.motion.sample_dt)
    return t, path(ss)


def plan_joint_move(
    q_from: np.ndarray,
    q_to: np.ndarray,
    cfg: PlanningConfig,
    *,
    arm: ArmModel | None = None,
    label: str = "transfer",
) -> JointTrajectory:
    """A straight joint-space move, rest to rest, within the joint speed/acc limits (and
    within the transfer speed at the fingertip when ``arm`` is given). Not gated here."""
    t, q = _joint_move(np.asarray(q_from, float), np.asarray(q_to, float), cfg, arm)
    return JointTrajectory(t, q, [label] * len(t))


def _joint_move(q_from: np.ndarray, q_to: np.ndarray, cfg: PlanningConfig, arm: ArmModel | None) -> tuple[np.ndarray, np.ndarray]:
    if np.max(np.abs(q_to - q_from)) < 1e-9:
        return np.zeros(1), q_from[None, :].copy()
    path = np.stack([q_from, q_to])
    s = np.array([0.0, 1.0])
    v_s = a_s = math.inf
    if arm is not None:
        # The fingertip's speed along s: sample its path (a joint line is a curve in space).
        u = np.linspace(0.0, 1.0, 41)
        pts = np.array([arm.fingertip_pose(q_from + x * (q_to - q_from))[:3, 3] for x in u])
        dp_ds = float(np.max(np.linalg.norm(np.diff(pts, axis=0), axis=1) / np.diff(u)))
        if dp_ds > 1e-9:
            v_s = cfg.motion.transfer_speed / dp_ds
            a_s = cfg.motion.cartesian_acc / dp_ds
    return _time_path(path, s, v_s, a_s, cfg)


# --------------------------------------------------------------------------- planning

@dataclass
class _Part:
    label: str
    q: np.ndarray  # K x 6 IK solutions along a Cartesian part
    s: np.ndarray  # their path positions, metres along the tool path
    speed: float  # Cartesian speed limit, m/s


def _solver(arm: ArmModel) -> IkSolver:
    # One solver per arm model: mink's Configuration and tasks are reusable.
    s = getattr(arm, "_ik_solver", None)
    if s is None:
        s = IkSolver(arm)
        arm._ik_solver = s  # type: ignore[attr-defined]
    return s


def _branch(q: np.ndarray) -> tuple[int, int]:
    """(elbow, wrist) configuration signs; a change means the IK switched solution family."""
    return int(np.sign(math.sin(q[2]))), int(np.sign(math.sin(q[4])))


def _input_reasons(push: Push, cfg: PlanningConfig, fingertip_radius: float) -> list[str]:
    lo, hi = np.array(cfg.safety.workspace_min), np.array(cfg.safety.workspace_max)
    reasons = []
    pts = np.concatenate(push.segments, axis=0)
    if np.any(pts[:, 2] - fingertip_radius < -cfg.safety.surface_tolerance):
        z = float(pts[:, 2].min())
        reasons.append(
            f"push below the table: fingertip centre at z = {z * 1000:.1f} mm, its bottom "
            f"{(z - fingertip_radius) * 1000:.1f} mm below the table surface"
        )
    out = np.any((pts < lo) | (pts > hi), axis=1)
    if out.any():
        p = pts[int(np.argmax(out))]
        reasons.append(f"workspace: push point ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m (table) outside the box {format_box(lo, hi)}")
    return reasons


def plan_push(
    push: Push,
    T_base_table: np.ndarray,
    q_start: np.ndarray,
    arm_model: ArmModel,
    cfg: PlanningConfig,
) -> Plan | Refusal:
    """Plan ``push`` from (and back to) the observation pose ``q_start``; gate the result."""
    t0 = time.perf_counter()
    mcfg = cfg.motion
    q_start = np.asarray(q_start, dtype=float)
    solver = _solver(arm_model)
    reasons = _input_reasons(push, cfg, arm_model.spec.fingertip_radius)

    def refuse(rs: list[str], stage: str, traj: JointTrajectory | None = None) -> Refusal:
        return Refusal(tuple(rs), stage, traj, time.perf_counter() - t0)

    # Cartesian waypoints (table frame) per part.
    cart_parts: list[tuple[str, np.ndarray, float]] = []
    prev_above: np.ndarray | None = None
    for seg in push.segments:
        z_safe = max(mcfg.approach_height, float(seg[:, 2].max()) + 0.01)
        above_start = np.array([seg[0, 0], seg[0, 1], z_safe])
        above_end = np.array([seg[-1, 0], seg[-1, 1], z_safe])
        if prev_above is not None and np.linalg.norm(above_start - prev_above) > 1e-9:
            cart_parts.append(("approach", interpolate_line(prev_above, above_start, mcfg.waypoint_spacing), mcfg.transfer_speed))
        cart_parts.append(("descend", interpolate_line(above_start, seg[0], mcfg.waypoint_spacing), mcfg.push_speed))
        path = interpolate_polyline(seg, mcfg.waypoint_spacing)
        if len(path) < 2:
            reasons.append("push: contact path has zero length")
            return refuse(reasons, "input")
        cart_parts.append(("push", path, mcfg.push_speed))
        cart_parts.append(("lift", interpolate_line(seg[-1], above_end, mcfg.waypoint_spacing), mcfg.push_speed))
        prev_above = above_end

    # IK along the Cartesian parts, each waypoint seeded from (and pulled toward) the last.
    branch0 = _branch(q_start)
    max_step = math.radians(cfg.safety.max_joint_step_deg)
    q_prev = q_start
    parts: list[_Part] = []
    wp, wq, wl = [], [], []
    err_p = err_r = 0.0
    first = True
    for label, pts, speed in cart_parts:
        qs = []
        p_base = (T_base_table[:3, :3] @ pts.T).T + T_base_table[:3, 3]
        for k, p in enumerate(pts):
            if not first and k == 0:
                qs.append(q_prev)  # shared with the previous part's last point
                continue
            T = fingertip_target(T_base_table, p, mcfg.tool_yaw_deg)
            r = solver.solve(
                T, q_prev, q_posture=q_prev,
                position_tolerance=mcfg.ik_position_tolerance,
                orientation_tolerance_deg=mcfg.ik_orientation_tolerance_deg,
            )
            where = f"{label} waypoint ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m (table)"
            if not r.ok:
                reach = float(np.linalg.norm(T[:3, 3]))
                reasons.append(
                    f"IK: {where} not reachable: fingertip error {r.position_error * 1000:.1f} mm / "
                    f"{r.orientation_error_deg:.2f} deg (tolerance {mcfg.ik_position_tolerance * 1000:.1f} mm / "
                    f"{mcfg.ik_orientation_tolerance_deg:.1f} deg); target {reach:.3f} m from the base origin"
                )
                return refuse(reasons, "ik")
            if not first and float(np.max(np.abs(r.q - q_prev))) > max_step:
                reasons.append(
                    f"IK: joint jump of {math.degrees(float(np.max(np.abs(r.q - q_prev)))):.1f} deg at {where} "
                    f"(> {cfg.safety.max_joint_step_deg:.1f} deg): near a singularity or a branch switch"
                )
                return refuse(reasons, "ik")
            if _branch(r.q) != branch0 and 0 not in branch0:
                reasons.append(f"IK: arm configuration (elbow/wrist) changed from the observation pose at {where}")
                return refuse(reasons, "ik")
            err_p, err_r = max(err_p, r.position_error), max(err_r, r.orientation_error_deg)
            qs.append(r.q)
            q_prev = r.q
            first = False
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p_base, axis=0), axis=1))])
        parts.append(_Part(label, np.array(qs), s, speed))
        wp.append(p_base)
        wq.append(np.array(qs))
        wl += [label] * len(pts)

    if reasons:  # input problems, found before any IK could fail
        return refuse(reasons, "input")

    q_above_first = parts[0].q[0]
    segments: list[tuple[str, np.ndarray, np.ndarray]] = []
    t, q = _joint_move(q_start, q_above_first, cfg, arm_model)
    segments.append(("approach", t, q))
    for part in parts:
        t, q = _time_path(part.q, part.s, part.speed, mcfg.cartesian_acc, cfg)
        segments.append((part.label, t, q))
    t, q = _joint_move(parts[-1].q[-1], q_start, cfg, arm_model)
    segments.append(("return", t, q))
    traj = _concatenate(segments)

    gate = check_trajectory(traj, arm_model, T_base_table, cfg.safety)
    if gate:
        return refuse(gate, "gate", traj)
    return Plan(
        push=push,
        trajectory=traj,
        waypoints=np.concatenate(wp, axis=0),
        waypoint_q=np.concatenate(wq, axis=0),
        waypoint_segments=wl,
        max_position_error=err_p,
        max_orientation_error_deg=err_r,
        planning_time_s=time.perf_counter() - t0,
    )


def _concatenate(segments: list[tuple[str, np.ndarray, np.ndarray]]) -> JointTrajectory:
    """Join rest-to-rest parts; each part's first point is the previous part's last."""
    times, qs, labels = [np.zeros(1)], [segments[0][2][:1]], [segments[0][0]]
    t_end = 0.0
    for label, t, q in segments:
        if len(t) < 2:
            continue  # a part that does not move
        times.append(t_end + t[1:])
        qs.append(q[1:])
        labels += [label] * (len(t) - 1)
        t_end += float(t[-1])
    return JointTrajectory(np.concatenate(times), np.concatenate(qs, axis=0), labels)


# --------------------------------------------------------------------------- home pose

def observation_pose(
    arm: ArmModel,
    T_base_table: np.ndarray,
    q_seed: np.ndarray,
    *,
    height: float = 0.66,
    tool_yaw_deg: float = 0.0,
) -> np.ndarray:
    """Joints where the wrist camera looks straight down at the table centre from ``height``.

    The camera's pose in the table frame is fixed (optical axis along -z of the table, its x
    axis at the tool yaw); the IK target is the fingertip pose that puts it there. Which of
    the UR5e's IK solutions comes out depends on ``q_seed`` (use an elbow-up seed).
    """
    from hardware.ur5e.model import T_flange_camera, T_flange_fingertip

    T_table_cam = np.eye(4)
    T_table_cam[:3, :3] = tool_rotation_table(tool_yaw_deg)  # the camera's axes are the flange's
    T_table_cam[:3, 3] = (0.0, 0.0, height)
    T_base_tip = T_base_table @ T_table_cam @ np.linalg.inv(T_flange_camera(arm.spec)) @ T_flange_fingertip(arm.spec)
    r = _solver(arm).solve(T_base_tip, np.asarray(q_seed, float), position_tolerance=1e-4, orientation_tolerance_deg=0.05)
    if not r.ok:
        raise ValueError(
            f"observation pose not reachable: camera {height} m above the table centre "
            f"(IK error {r.position_error * 1000:.1f} mm / {r.orientation_error_deg:.2f} deg)"
        )
    return r.q


def table_pose(x: float, y: float, z: float, yaw_deg: float) -> np.ndarray:
    """T_base_table from config.toml's [table] x, y, z, yaw_deg."""
    T = np.eye(4)
    T[:3, :3] = _rz(math.radians(yaw_deg))
    T[:3, 3] = (x, y, z)
    return T
