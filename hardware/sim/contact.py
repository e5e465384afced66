"""Contact forces on the twin's robot, as a real controller's protective stop would judge them."""

from __future__ import annotations

import mujoco
import numpy as np


def _worst(world, keep) -> tuple[float, str]:
    m, d = world.model, world.data
    robot = world.robot_geom_set
    force = np.zeros(6)
    worst, what = 0.0, ""
    for i in range(d.ncon):
        c = d.contact[i]
        g1, g2 = int(c.geom1), int(c.geom2)
        if (g1 not in robot and g2 not in robot) or not keep(g1, g2):
            continue
        mujoco.mj_contactForce(m, d, i, force)
        f = abs(float(force[0]))
        if f > worst:
            n1 = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g1)
            n2 = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g2)
            worst, what = f, f"{n1} and {n2}"
    return worst, what


def _pushing(world, g1: int, g2: int) -> bool:
    """The tool's pushing end (``world.push_tool_geoms``) on a scene object: the intended contact."""
    tool, objects = world.push_tool_geoms, world.object_geom_set
    return (g1 in tool and g2 in objects) or (g2 in tool and g1 in objects)


def worst_robot_contact(world, allow_fingertip_on_objects: bool = True) -> tuple[float, str]:
    """(largest normal force in N, "geomA and geomB") over the contacts that involve a robot
    geom; (0.0, "") when there are none. The tool's pushing end (the fingertip, and on the arm
    the rod's lowest section) on a scene object is the intended contact and is left out (unless
    ``allow_fingertip_on_objects`` is False; ``worst_push_contact`` judges it); the pushing end
    on the table or a wall, and any other part of the arm or tool touching anything, count."""
    if not allow_fingertip_on_objects:
        return _worst(world, lambda g1, g2: True)
    return _worst(world, lambda g1, g2: not _pushing(world, g1, g2))


def worst_push_contact(world) -> tuple[float, str]:
    """(largest normal force in N, "geomA and geomB") of the tool's pushing end on scene
    objects: what a push into a jam presses with (a real arm's TCP force limit while pushing)."""
    return _worst(world, lambda g1, g2: _pushing(world, g1, g2))
