"""The table touched with the tool: where the fingertip really meets the bare table.

The camera calibration puts the table where the D415's depth and the board say, so a depth
bias becomes a height error, and on low objects the fingertip runs within millimetres of the
table on purpose. Here the arm measures it: at ``[calibration] touch_points`` points of the
workspace the fingertip goes to ``APPROACH_HEIGHT`` above the table the calibration believes,
then comes straight down: at FAST_SPEED to ``touch_search_mm`` above the believed table, then
at ``touch_speed_mm_s`` (at most 10 mm/s) until the TCP force reaches ``touch_force_n`` (the
UR5e driver's ``touch``: the push guard's own mechanism, a servoJ descent that ends at the
first force threshold), at most ``touch_search_mm`` below the believed table. A table more than
the search depth above the believed one is met at FAST_SPEED: the contact force limit then
stops the arm (a protective stop), as for any collision. The measured joints at that instant, through the arm's fitted kinematics, give
the fingertip's centre; the table is its radius below. A plane through the touched points is
then compared with the calibration's table plane.

Everything is planned with the driver's kinematics and gated; the descent's gate is drawn
around the table lowered by the search depth, which is how far below the believed surface
the fingertip may go.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hardware.types import JointTrajectory, Segment

APPROACH_HEIGHT = 0.03  # m: the fingertip's lowest point above the believed table before a descent
FAST_SPEED = 0.010  # m/s: the descent's first part, down to the search depth above the believed table
WAYPOINT_SPACING = 0.001  # m along the descent
SEARCH_MARGIN = 0.002  # m: the descent's gate table lies this much below the deepest point


class TouchFailed(Exception):
    """The touch-off could not measure the table (a point found no table, or IK/the gate
    refused a move); one line."""


@dataclass(frozen=True)
class TouchedPoint:
    xy: tuple[float, float]  # where it was aimed, believed table frame, m
    surface_base: np.ndarray  # the table point touched, base frame
    offset_mm: float  # its height above the believed table plane (along its normal), mm
    force_n: float  # the force mean that stopped the descent


@dataclass(frozen=True)
class TouchResult:
    points: list[TouchedPoint]
    normal_base: np.ndarray  # the touched plane's unit normal (up), base frame
    d_m: float  # the plane: normal . p = d
    centre_offset_mm: float  # the touched plane's height over the believed table's origin, along its normal
    tilt_deg: float  # between the touched plane and the believed one
    rms_mm: float  # of the points about their own plane
    tolerance_mm: float

    @property
    def worst_mm(self) -> float:
        return max([abs(p.offset_mm) for p in self.points] + [abs(self.centre_offset_mm)])

    @property
    def agrees(self) -> bool:
        return self.worst_mm <= self.tolerance_mm

    def corrected_table(self, T_base_table: np.ndarray) -> np.ndarray:
        """The believed table pose moved onto the touched plane: tilted by the least rotation
        that takes its normal to the touched one, its origin moved along its normal onto it."""
        T = np.array(T_base_table, dtype=float)
        n_old, n_new = T[:3, 2], self.normal_base
        axis = np.cross(n_old, n_new)
        s, c = float(np.linalg.norm(axis)), float(n_old @ n_new)
        R = np.eye(3)
        if s > 1e-12:
            k = axis / s
            K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
            R = np.eye(3) + s * K + (1.0 - c) * K @ K
        out = np.eye(4)
        out[:3, :3] = R @ T[:3, :3]
        out[:3, 3] = T[:3, 3] + n_old * (self.centre_offset_mm / 1000.0)
        return out

    def to_dict(self) -> dict:
        return {"points": [{"xy_m": list(p.xy), "surface_base_m": [round(float(v), 6) for v in p.surface_base],
                            "offset_mm": round(p.offset_mm, 3), "force_n": round(p.force_n, 2)} for p in self.points],
                "normal_base": [float(v) for v in self.normal_base], "d_m": float(self.d_m),
                "centre_offset_mm": round(self.centre_offset_mm, 3), "tilt_deg": round(self.tilt_deg, 4),
                "rms_mm": round(self.rms_mm, 4), "worst_mm": round(self.worst_mm, 3),
                "tolerance_mm": self.tolerance_mm, "agrees": self.agrees}


def touch_targets(n: int, radius: float) -> list[tuple[float, float]]:
    """``n`` points on a circle of ``radius`` about the table's centre (table frame, m)."""
    return [(radius * math.cos(math.pi / 4 + 2 * math.pi * k / n), radius * math.sin(math.pi / 4 + 2 * math.pi * k / n))
            for k in range(n)]


def fit_plane(points: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, float, float]:
    """(unit normal on ``up``'s side, d, RMS distance) of the least-squares plane n . p = d."""
    P = np.asarray(points, dtype=float)
    centre = P.mean(axis=0)
    n = np.linalg.svd(P - centre)[2][-1]
    if n @ up < 0:
        n = -n
    d = float(n @ centre)
    return n, d, float(np.sqrt(np.mean((P @ n - d) ** 2)))


def _line(T_base_table: np.ndarray, xy, z0: float, z1: float) -> np.ndarray:
    zs = np.linspace(z0, z1, max(int(math.ceil(abs(z0 - z1) / WAYPOINT_SPACING)), 1) + 1)
    return np.array([(T_base_table @ np.array([xy[0], xy[1], z, 1.0]))[:3] for z in zs])


def _ik_path(planner, points: np.ndarray, R: np.ndarray, q_seed: np.ndarray, what: str) -> np.ndarray:
    qs, q = [], q_seed
    for p in points:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, p
        r = planner.ik.solve(T, q, position_tolerance=2e-5, orientation_tolerance_deg=0.05)
        if not r.ok:
            raise TouchFailed(f"{what}: no joint solution puts the fingertip at {np.round(p, 4).tolist()} (base frame)")
        q = r.q.copy()
        qs.append(q)
    return np.array(qs)


def touch_table(robot, planner, touch_planner, T_base_table: np.ndarray, *, home: np.ndarray, points: int,
                radius: float, speed: float, force_n: float, search: float, fingertip_radius: float,
                tolerance_mm: float, log=lambda text: None) -> TouchResult:
    """Touch the table at ``points`` points and fit their plane (see the module's docstring).
    ``planner`` is gated on the believed table ``T_base_table``, ``touch_planner`` on it lowered
    by ``search`` (+ SEARCH_MARGIN); both plan with the robot driver's kinematics. The arm ends at
    ``home``. TouchFailed when a point finds no table or a move is refused."""
    from hardware.ur5e.model import T_flange_fingertip

    T_ft = T_flange_fingertip(planner.arm.spec)
    up = T_base_table[:3, 2]
    R_tool = planner.arm.fingertip_pose(home)[:3, :3]  # as at the observation pose: the rod straight down
    r = fingertip_radius
    touched: list[TouchedPoint] = []

    def run(plan, what: str):
        if not plan.ok:
            raise TouchFailed(f"{what}: {plan.reason}")
        robot.execute(plan.trajectory)

    for k, xy in enumerate(touch_targets(points, radius)):
        above = _line(T_base_table, xy, r + APPROACH_HEIGHT, r + APPROACH_HEIGHT)[:1]
        q_above = _ik_path(planner, above, R_tool, home, f"touch point {k + 1}")[0]
        run(planner.plan_joint_move(robot.joint_positions(), q_above), f"the move above touch point {k + 1}")
        z_slow = min(r + search, r + APPROACH_HEIGHT)
        line = _line(T_base_table, xy, r + APPROACH_HEIGHT, r - search)
        qs = _ik_path(touch_planner, line, R_tool, q_above, f"the descent at touch point {k + 1}")
        heights = (line - T_base_table[:3, 3]) @ up
        steps = np.linalg.norm(np.diff(line, axis=0), axis=1)
        slow = heights[1:] < z_slow - 1e-9  # the step ends in the search band
        times = np.concatenate([[0.0], np.cumsum(steps / np.where(slow, speed, max(FAST_SPEED, speed)))])
        labels = [Segment.DESCEND.value] + [Segment.PUSH.value if sl else Segment.DESCEND.value for sl in slow]
        traj = JointTrajectory(times, qs, labels)
        reasons = touch_planner.gate.check(traj)
        if reasons:
            raise TouchFailed(f"the descent at touch point {k + 1}: {'; '.join(reasons)}")
        stop = robot.touch(traj, force_n, max_speed=max(FAST_SPEED, speed), T_flange_tip=T_ft)
        if stop is None or stop.joints is None:
            # Nothing touched: back up to where the descent began before saying so.
            run(touch_planner.plan_joint_move(robot.joint_positions(), q_above, Segment.LIFT),
                f"the lift at point {k + 1}")
            raise TouchFailed(f"touch point {k + 1} at table ({xy[0]:+.3f}, {xy[1]:+.3f}) m: no contact down to "
                              f"{search * 1000:.0f} mm below where the calibration puts the table: the table is "
                              f"lower than that, or the point is off it")
        q_hit = np.asarray(stop.joints, dtype=float)
        from hardware.ur5e.dh import fk_dh

        tip = (fk_dh(q_hit, robot.kinematics) @ T_ft)[:3, 3]
        surface = tip - r * up
        offset_mm = float(up @ (surface - T_base_table[:3, 3])) * 1000.0
        touched.append(TouchedPoint(tuple(float(v) for v in xy), surface, offset_mm, float(stop.force_n)))
        log(f"  touch point {k + 1}/{points} at table ({xy[0]:+.3f}, {xy[1]:+.3f}) m: the table is {offset_mm:+.2f} mm "
            f"from the calibration's ({stop.force_n:.1f} N)")
        run(touch_planner.plan_joint_move(robot.joint_positions(), q_above, Segment.LIFT), f"the lift at point {k + 1}")
    run(planner.plan_joint_move(robot.joint_positions(), home), "the move back to the observation pose")

    P = np.array([p.surface_base for p in touched])
    n, d, rms = fit_plane(P, up)
    o = T_base_table[:3, 3]
    centre = (d - float(n @ o)) / float(n @ up) * 1000.0  # along the believed normal, from its origin
    tilt = math.degrees(math.acos(float(np.clip(n @ up, -1.0, 1.0))))
    return TouchResult(touched, n, d, centre, tilt, rms * 1000.0, tolerance_mm)
