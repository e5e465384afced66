"""Slide (paper, Section IV-C), with walls only: when the target is within wall_near_distance
of a wall, the finger on top of the target drags it slide_distance toward the table centre,
lifts, and pushes it slide_push_distance further toward the centre from behind. It has no
parameters; its networks see the push-target visual state.
"""

from __future__ import annotations

import numpy as np

from policies.primitives.base import ActionSpace, Primitive, segment, wall_room
from policies.push import Invalid, Push

NAME = "slide"
# m: how far short of slide_distance a drag may fall and still leave room for the second
# segment's start (the twin's rubber tip drags a box 2.1-2.4 cm of 3).
SLIDE_SHORTFALL = 0.01


def action_space(spec) -> ActionSpace:
    """No parameters."""
    return ActionSpace((), (), np.zeros(0), np.zeros(0))


def slide_valid(obs, spec=None) -> tuple[bool, str]:
    """(valid, reason): the cell has walls and the target's hull is within wall_near_distance
    of one. ``spec`` defaults to ``obs.spec``."""
    spec = obs.spec if spec is None else spec
    if not obs.walls:
        return False, "slide needs walls ([table] walls = true)"
    gap = float(np.min(obs.edge_gaps))
    if gap >= spec.wall_near_distance:
        return False, f"target is {gap:.3f} m from the nearest wall; slide needs < {spec.wall_near_distance} m"
    return True, ""


def slide(obs, spec) -> Push | Invalid:
    """Slide the target away from the wall toward the table centre, then push it on.

    Segment 1: the fingertip comes down on the target centre from finger_clearance above its
    top, presses slide_press_depth into it (fingertip centre at target top + fingertip_radius -
    slide_press_depth, so friction drags the target) and drags it slide_distance toward the
    table centre. (It starts above the top: a finger put down already pressed into the target
    would be a collision at the push start.) Segment 2
    (after a lift): from behind the slid target (its extent along the direction + fingertip
    radius + clearance, plus SLIDE_SHORTFALL for a drag that falls short, within the room the
    wall behind leaves) to slide_push_distance past its centre, at push-target height.
    """
    ok, reason = slide_valid(obs, spec)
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
    z_above = obs.target_height + spec.fingertip_radius + spec.finger_clearance
    seg1 = np.vstack([[c[0], c[1], z_above], segment([c, c + spec.slide_distance * u], z_top)])
    c2 = c + spec.slide_distance * u
    back = float(np.max((obs.target_hull - c) @ -u)) if len(obs.target_hull) else obs.target_half_size
    # Behind where the drag leaves the target, allowing for it to fall short (the rubber tip
    # drags a box 2.1-2.4 cm of 3), but never closer to the wall behind than the finger's reach.
    behind = back + spec.finger_reach + SLIDE_SHORTFALL - spec.slide_distance
    start = c - min(behind, wall_room(obs, c, -u, spec)) * u
    z_push = max(0.5 * obs.target_height, spec.fingertip_radius)
    seg2 = segment([start, c2 + spec.slide_push_distance * u], z_push)
    return Push("slide", (), (seg1, seg2))


PRIMITIVE = Primitive(NAME, (), action_space, slide_valid, lambda obs: obs.V_push_target,
                      lambda obs, action, spec: slide(obs, spec))
