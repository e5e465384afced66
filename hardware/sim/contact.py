"""Contact forces on the twin's robot, as a real controller's protective stop would judge them."""

from __future__ import annotations

import mujoco
import numpy as np


def worst_robot_contact(world, allow_fingertip_on_objects: bool = True) -> tuple[float, str]:
    """(largest normal force in N, "geomA and geomB") over the contacts that involve a robot
    geom; (0.0, "") when there are none. The fingertip pushing a scene object is the intended
    contact and is left out (unless ``allow_fingertip_on_objects`` is False); the fingertip on
    the table or a wall, and any other part of the arm or tool touching anything, count."""
    m, d = world.model, world.data
    robot, objects, tip = world.robot_geom_set, world.object_geom_set, world.fingertip_geom
    force = np.zeros(6)
    worst, what = 0.0, ""
    for i in range(d.ncon):
        c = d.contact[i]
        g1, g2 = int(c.geom1), int(c.geom2)
        if g1 not in robot and g2 not in robot:
            continue
        if allow_fingertip_on_objects and ((g1 == tip and g2 in objects) or (g2 == tip and g1 in objects)):
            continue
        mujoco.mj_contactForce(m, d, i, force)
        f = abs(float(force[0]))
        if f > worst:
            n1 = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g1)
            n2 = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g2)
            worst, what = f, f"{n1} and {n2}"
    return worst, what
