"""Push-obstacle (paper, Section III-C1): from above the target centre a fixed distance
push_obstacle_distance + b along theta. Valid only when an obstacle taller than target top +
finger_margin lies in the disc (V_push_obstacle has enough pixels > 0.75).

The finger's centre passes at target top + max(finger_margin, fingertip_radius +
finger_clearance): its lowest point at least finger_clearance above the target's top. With
finger_margin equal to the fingertip radius (the default) the finger would graze the top, and
any error in the seen height (a round top under the height percentile, 1 mm of calibration,
depth noise) puts it into the target: a collision at the push start.

With walls the finger stops where it would meet a wall (base.wall_room); an action whose
push the wall would cut below push_obstacle_distance / 2 is invalid.
"""

from __future__ import annotations

import math

import numpy as np

from policies.primitives.base import ActionSpace, Primitive, check_theta, segment, unit, wall_room
from policies.push import Invalid, Push

NAME = "push_obstacle"


def action_space(spec) -> ActionSpace:
    """theta in [-pi, pi)."""
    return ActionSpace(("theta",), ("rad",), np.array([-math.pi]), np.array([math.pi]))


def push_obstacle_valid(obs, spec=None) -> bool:
    """An obstacle taller than the push height lies in the push disc (enough pooled V pixels
    above 0.75, i.e. fully obstacle). ``spec`` defaults to ``obs.spec``."""
    spec = obs.spec if spec is None else spec
    return int(np.count_nonzero(obs.V_push_obstacle > 0.75)) >= spec.push_obstacle_min_pixels


def validity(obs, spec) -> tuple[bool, str]:
    if push_obstacle_valid(obs, spec):
        return True, ""
    return False, (f"no obstacle taller than {obs.target_height + spec.finger_margin:.3f} m within "
                   f"{obs.push_obstacle_radius:.3f} m of the target")


def push_height_above_top(spec) -> float:
    """How far above the target's top the finger's centre passes (m)."""
    return max(spec.finger_margin, spec.finger_reach)


def push_obstacle(obs, theta: float, spec) -> Push | Invalid:
    """Push from above the target centre, push_obstacle_distance + b along theta."""
    theta = check_theta(theta)
    ok, reason = validity(obs, spec)
    if not ok:
        return Invalid(NAME, reason)
    z = obs.target_height + push_height_above_top(spec)
    p1 = obs.target_xy
    length = min(obs.push_obstacle_radius, wall_room(obs, p1, unit(theta), spec))
    if length < 0.5 * spec.push_obstacle_distance:
        return Invalid(NAME, f"a wall {length:.3f} m from the target along theta={math.degrees(theta):.0f} deg "
                             f"leaves less than {0.5 * spec.push_obstacle_distance:.3f} m of push")
    p2 = p1 + length * unit(theta)
    return Push(NAME, (theta,), (segment([p1, p2], z),))


PRIMITIVE = Primitive(NAME, ("theta",), action_space, validity, lambda obs: obs.V_push_obstacle,
                      lambda obs, action, spec: push_obstacle(obs, action[0], spec))
