"""Push-target (paper, Section III-B1): push the target along theta so the finger ends d past
its centre.

The push moves the target in direction theta, so the finger starts on the opposite side:
march from the target centre along theta + pi, one pixel at a time, to the first cell where a
square patch of side 2*(fingertip_radius + finger_clearance) sees only table; that is p1. The
finger goes from p1 through the target centre to p2 = target + d*(cos theta, sin theta), at
height max(target_height / 2, fingertip_radius). Always valid as a primitive; a single action
is invalid when p1 would be off the table (or closer than spec.p1_edge_margin to an edge).
With walls the finger stops where it would meet a wall (base.wall_room): d is shortened to
that, and an action is invalid when the wall leaves less than the shortest push.
A malformed action (non-finite, d out of range) raises ValueError.
"""

from __future__ import annotations

import math

import numpy as np

from policies.primitives.base import ALWAYS_VALID, ActionSpace, Primitive, check_theta, segment, unit, wall_room
from policies.push import Invalid, Push

NAME = "push_target"


def action_space(spec) -> ActionSpace:
    """theta in [-pi, pi), d in [push_target_distance]."""
    dmin, dmax = spec.push_target_distance
    return ActionSpace(("theta", "d"), ("rad", "m"), np.array([-math.pi, dmin]), np.array([math.pi, dmax]))


def push_target_start(obs, theta: float) -> np.ndarray | None:
    """p1 (xy) for a push of the target along theta: the first cell on the ray from the target
    centre along theta + pi whose finger patch sees only table, or None if the ray leaves the
    grid first."""
    grid = obs.grid
    step = -unit(theta) * grid.pixel_size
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
    theta = check_theta(theta)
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
    room = wall_room(obs, obs.target_xy, unit(theta), spec)
    if room < dmin:
        return Invalid("push_target", f"a wall {room:.3f} m beyond the target along theta={math.degrees(theta):.0f} deg "
                                      f"leaves less than the shortest push ({dmin} m)")
    d = min(d, room)
    p2 = obs.target_xy + d * unit(theta)
    z = max(0.5 * obs.target_height, spec.fingertip_radius)
    return Push("push_target", (theta, d), (segment([p1, p2], z),))


PRIMITIVE = Primitive(NAME, ("theta", "d"), action_space, ALWAYS_VALID, lambda obs: obs.V_push_target,
                      lambda obs, action, spec: push_target(obs, action[0], action[1], spec))
