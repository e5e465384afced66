"""Pushing primitives (paper, Sections III-A2, III-B1, III-C1, IV-C): action -> push geometry.

All geometry is in the table frame; heights are fingertip-centre heights above the table.
theta is measured from +x toward +y. Each function returns a ``Push`` or an ``Invalid`` with a
reason a person can read; a malformed action (non-finite, d out of range) raises ValueError.

push_target(theta, d): the push moves the target in direction theta, so the finger starts on the
    opposite side: march from the target centre along theta + pi, one pixel at a time, to the
    first cell where a square patch of side 2*(fingertip_radius + finger_clearance) sees only
    table; that is p1. The finger goes from p1 through the target centre to
    p2 = target + d*(cos theta, sin theta), at height max(target_height / 2, fingertip_radius).
    Invalid when p1 would be off the table (or closer than spec.p1_edge_margin to an edge).
push_obstacle(theta): from above the target centre (height target top + finger_margin) a fixed
    distance push_obstacle_distance + b along theta. Valid only when an obstacle taller than
    that height lies in the disc (V_push_obstacle has enough pixels > 0.75).
slide(): with walls only, when the target is within wall_near_distance of a wall: the finger on
    top of the target drags it slide_distance toward the table centre, lifts, and pushes it
    slide_push_distance further toward the centre from behind.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from policies.push import Invalid, Push

__all__ = [
    "ActionSpace",
    "action_spaces",
    "push_target",
    "push_target_start",
    "push_obstacle",
    "push_obstacle_valid",
    "slide",
    "slide_valid",
    "PRIMITIVES",
]

PRIMITIVES = ("push_target", "push_obstacle", "slide")


class ActionSpace(NamedTuple):
    """Box action space of a primitive: names, low, high (theta is half-open: [-pi, pi))."""

    names: tuple[str, ...]
    low: np.ndarray
    high: np.ndarray

    @property
    def dim(self) -> int:
        return len(self.names)

    def from_unit(self, u) -> np.ndarray:
        """Map an action in [-1, 1]^dim (a tanh output) to this range."""
        u = np.clip(np.asarray(u, dtype=float), -1.0, 1.0)
        return self.low + 0.5 * (u + 1.0) * (self.high - self.low)

    def to_unit(self, a) -> np.ndarray:
        a = np.asarray(a, dtype=float)
        return 2.0 * (a - self.low) / (self.high - self.low) - 1.0


def action_spaces(spec) -> dict[str, ActionSpace]:
    """Action spaces: push_target (theta in [-pi, pi), d in push_target_distance),
    push_obstacle (theta), slide (no parameters)."""
    dmin, dmax = spec.push_target_distance
    return {
        "push_target": ActionSpace(("theta", "d"), np.array([-math.pi, dmin]), np.array([math.pi, dmax])),
        "push_obstacle": ActionSpace(("theta",), np.array([-math.pi]), np.array([math.pi])),
        "slide": ActionSpace((), np.zeros(0), np.zeros(0)),
    }


def _unit(theta: float) -> np.ndarray:
    return np.array([math.cos(theta), math.sin(theta)])


def _check_theta(theta) -> float:
    theta = float(theta)
    if not math.isfinite(theta):
        raise ValueError(f"theta must be finite, got {theta}")
    return theta


def _segment(points_xy, z: float) -> np.ndarray:
    p = np.asarray(points_xy, dtype=float).reshape(-1, 2)
    return np.column_stack([p, np.full(len(p), float(z))])


# -- push-target --------------------------------------------------------------------------------
def push_target_start(obs, theta: float) -> np.ndarray | None:
    """p1 (xy) for a push of the target along theta: the first cell on the ray from the target
    centre along theta + pi whose finger patch sees only table, or None if the ray leaves the
    grid first."""
    grid = obs.grid
    step = -_unit(theta) * grid.pixel_size
    n_max = int(math.ceil(math.hypot(grid.rows, grid.cols))) + 1
    s = np.arange(n_max, dtype=float)[:, None]
    pts = obs.target_xy[None, :] + s * step[None, :]
    rc = grid.xy_to_rc(pts)
    inside = grid.in_bounds(rc)
    # stop at the first point outside the grid
    first_out = int(np.argmin(inside)) if not inside.all() else n_max
    rc = rc[:first_out]
    free = ~obs.finger_blocked[rc[:, 0], rc[:, 1]]
    if not free.any():
        return None
    k = int(np.argmax(free))
    return pts[k].copy()


def push_target(obs, theta: float, d: float, spec) -> Push | Invalid:
    """Push the target along theta so the finger ends d past the target centre."""
    theta = _check_theta(theta)
    d = float(d)
    dmin, dmax = spec.push_target_distance
    if not (math.isfinite(d) and dmin - 1e-9 <= d <= dmax + 1e-9):
        raise ValueError(f"push_target d={d} outside [{dmin}, {dmax}]")
    p1 = push_target_start(obs, theta)
    if p1 is None:
        return Invalid("push_target", f"no free start for the finger behind the target along theta={math.degrees(theta):.0f} deg")
    grid = obs.grid
    if not grid.on_table(p1):
        return Invalid("push_target", f"start point ({p1[0]:.3f}, {p1[1]:.3f}) is off the table")
    if spec.p1_edge_margin > 0 and not grid.on_table(p1, spec.p1_edge_margin):
        return Invalid(
            "push_target",
            f"start point ({p1[0]:.3f}, {p1[1]:.3f}) is within {spec.p1_edge_margin} m of a table edge",
        )
    p2 = obs.target_xy + d * _unit(theta)
    z = max(0.5 * obs.target_height, spec.fingertip_radius)
    return Push("push_target", (theta, d), (_segment([p1, p2], z),))


# -- push-obstacle ------------------------------------------------------------------------------
def push_obstacle_valid(obs, spec=None) -> bool:
    """An obstacle taller than the push height lies in the push disc (enough pooled V pixels
    above 0.75, i.e. fully obstacle). ``spec`` defaults to ``obs.spec``."""
    spec = obs.spec if spec is None else spec
    return int(np.count_nonzero(obs.V_push_obstacle > 0.75)) >= spec.push_obstacle_min_pixels


def push_obstacle(obs, theta: float, spec) -> Push | Invalid:
    """Push from above the target centre, push_obstacle_distance + b along theta."""
    theta = _check_theta(theta)
    if not push_obstacle_valid(obs, spec):
        return Invalid(
            "push_obstacle",
            f"no obstacle taller than {obs.target_height + spec.finger_margin:.3f} m within "
            f"{obs.push_obstacle_radius:.3f} m of the target",
        )
    z = obs.target_height + spec.finger_margin
    p1 = obs.target_xy
    p2 = p1 + obs.push_obstacle_radius * _unit(theta)
    return Push("push_obstacle", (theta,), (_segment([p1, p2], z),))


# -- slide --------------------------------------------------------------------------------------
def _has_walls(obs, walls: bool | None) -> bool:
    return bool(obs.walls) if walls is None else bool(walls)


def slide_valid(obs, spec=None, walls: bool | None = None) -> tuple[bool, str]:
    """(valid, reason): walls exist and the target's hull is within wall_near_distance of one.
    ``spec`` defaults to ``obs.spec``, ``walls`` to ``obs.walls``."""
    spec = obs.spec if spec is None else spec
    if not _has_walls(obs, walls):
        return False, "slide needs walls (Env-3)"
    gap = float(np.min(obs.edge_gaps))
    if gap >= spec.wall_near_distance:
        return False, f"target is {gap:.3f} m from the nearest wall; slide needs < {spec.wall_near_distance} m"
    return True, ""


def slide(obs, spec, walls: bool | None = None) -> Push | Invalid:
    """Slide the target away from the wall toward the table centre, then push it on.

    Segment 1: the fingertip resting on the target top and pressed slide_press_depth into it
    (fingertip centre at target top + fingertip_radius - slide_press_depth, so friction drags
    the target), from the target centre slide_distance toward the table centre. Segment 2 (after a lift): from
    behind the slid target (its extent along the direction + fingertip radius + clearance)
    to slide_push_distance past its centre, at push-target height. ``walls`` defaults to
    ``obs.walls``.
    """
    ok, reason = slide_valid(obs, spec, walls)
    if not ok:
        return Invalid("slide", reason)
    c = np.asarray(obs.target_xy, dtype=float)
    norm = float(np.linalg.norm(c))
    if norm > 1e-6:
        u = -c / norm
    else:  # at the centre: away from the nearest wall
        k = int(np.argmin(obs.edge_gaps))
        u = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]][k])
    z_top = obs.target_height + spec.fingertip_radius - spec.slide_press_depth
    seg1 = _segment([c, c + spec.slide_distance * u], z_top)
    c2 = c + spec.slide_distance * u
    back = float(np.max((obs.target_hull - c) @ -u)) if len(obs.target_hull) else obs.target_half_size
    start = c2 - (back + spec.fingertip_radius + spec.finger_clearance) * u
    z_push = max(0.5 * obs.target_height, spec.fingertip_radius)
    seg2 = _segment([start, c2 + spec.slide_push_distance * u], z_push)
    return Push("slide", (), (seg1, seg2))
