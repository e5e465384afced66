"""Contact forces on the twin's robot, as a real controller's protective stop would judge them."""

from __future__ import annotations

import mujoco
import numpy as np


def robot_contacts(world) -> tuple[float, str, float, str]:
    """One pass over the contacts that involve a robot geom: (largest collision force in N, its
    "geomA and geomB", largest push force in N, its "geomA and geomB"); 0.0 and "" when none.

    A push is the tool's pushing end (``world.push_tool_geoms``: the fingertip and, on the arm,
    the rod's lowest section) on a scene object, the intended contact. Everything else (the
    pushing end on the table or a wall, any other part of the arm or tool touching anything) is
    a collision."""
    m, d = world.model, world.data
    worst = [0.0, "", 0.0, ""]
    g = d.contact.geom  # ncon x 2
    g1, g2 = g[:, 0], g[:, 1]
    robot = world.robot_geom_mask
    involved = np.flatnonzero(robot[g1] | robot[g2])
    if involved.size == 0:
        return 0.0, "", 0.0, ""
    tool, objects = world.push_tool_mask, world.object_geom_mask
    pushing = (tool[g1] & objects[g2]) | (tool[g2] & objects[g1])
    force = np.zeros(6)
    for i in involved:  # in contact order, so the first of equal forces names the pair
        k = 2 if pushing[i] else 0
        mujoco.mj_contactForce(m, d, int(i), force)
        f = abs(float(force[0]))
        if f > worst[k]:
            n1 = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g1[i]))
            n2 = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g2[i]))
            worst[k], worst[k + 1] = f, f"{n1} and {n2}"
    return worst[0], worst[1], worst[2], worst[3]


def worst_robot_contact(world) -> tuple[float, str]:
    """(largest collision force in N, "geomA and geomB"): ``robot_contacts`` without the pushes."""
    return robot_contacts(world)[:2]


def worst_push_contact(world) -> tuple[float, str]:
    """(largest push force in N, "geomA and geomB"): what a push into a jam presses with (a
    real arm's TCP force limit while pushing judges it)."""
    return robot_contacts(world)[2:]
