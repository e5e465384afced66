"""The UR5e twin executing planned pushes: the fingertip follows the line, objects move, and a
blocked push ends in a protective stop raised by the contact physics."""

from __future__ import annotations

import numpy as np
import pytest

from hardware.errors import ProtectiveStop
from hardware.sim.scene import ObjectSpec, SceneSpec, yaw_quat
from policies.push import Push


def _session(cfg, env="env1"):
    from tso_app.session import build_session

    s = build_session(cfg, fake=True, mode="arm", env=env)  # env3: a walled cell
    s.connect()
    return s


def _scene(xy, half=(0.015, 0.015, 0.01)):
    return SceneSpec("custom", 0, [ObjectSpec("target", half, (*xy, half[2]), yaw_quat(0.0), True, (0.9, 0.1, 0.1, 1))])


def _line_push(a, b, z):
    return Push("push_target", (0.0, 0.05), (np.array([[*a, z], [*b, z]]),))


@pytest.mark.parametrize("xy, direction", [((0.0, 0.0), (1.0, 0.0)), ((-0.12, 0.10), (0.0, -1.0)), ((0.15, -0.15), (-0.7071, 0.7071))])
def test_arm_push_follows_the_planned_line_and_moves_the_box(cfg, xy, direction):
    s = _session(cfg)
    s.twin.load(_scene(xy))
    u = np.array(direction)
    start = np.array(xy) - 0.05 * u
    end = np.array(xy) + 0.05 * u
    plan = s.execution.plan(_line_push(start, end, 0.01))
    assert plan.ok, plan.reason
    before = s.twin.world.object_pose("target")[:3, 3].copy()
    result = s.execution.execute(plan)
    after = s.twin.world.object_pose("target")[:3, 3]
    track = result["fingertip_tracking"]
    assert track["samples"] > 20
    assert track["max_m"] < 0.001 and track["mean_m"] < 0.0005
    moved = after[:2] - before[:2]
    # The finger meets the box's near face (1.5 cm before its centre, plus the 5 mm finger
    # radius) and carries it until the finger is 5 cm past the centre: about 7 cm.
    assert 0.055 < moved @ u < 0.08
    # A point finger on a face is unstable (the box turns and slides off the line a little).
    assert abs(moved @ np.array([-u[1], u[0]])) < 0.025
    # And the arm is back at the observation pose.
    assert np.allclose(s.robot.joint_positions(), cfg.robot.home_joints, atol=np.radians(0.2))


def test_arm_push_into_a_wall_raises_a_protective_stop(cfg):
    s = _session(cfg, env="env3")
    s.twin.load(_scene((0.21, 0.0)))
    # A push that drives the box into the +x wall: the finger gets blocked and the contact
    # force rises past the limit.
    plan = s.execution.plan(_line_push((0.17, 0.0), (0.25, 0.0), 0.01))
    assert plan.ok, plan.reason
    # The pushing end on the box is the intended contact: it is judged by the arm's limit while
    # pushing ([safety] push_force_limit), as the real arm's TCP force is, not by the 12 N one.
    limit = f"{cfg.safety.push_force_limit:.0f}"
    with pytest.raises(ProtectiveStop, match=rf"N push \(20 ms mean\) between (fingertip|ur5e_rod_tip) and target \(limit {limit} N\)"):
        s.execution.execute(plan)
    st = s.robot.status()
    assert st.protective_stop and not st.ok
    # Stopped: the arm holds where it is (it only relaxes by its servo compliance, ~0.1 deg,
    # as the blocked contact lets go).
    q0 = s.robot.joint_positions()
    s.twin.world.step(200)
    assert np.allclose(s.robot.joint_positions(), q0, atol=np.radians(0.5))
    with pytest.raises(ProtectiveStop):
        s.execution.execute(plan)


def test_the_rod_tip_on_an_object_is_a_push_and_the_rod_above_it_a_collision(cfg):
    """The rod's lowest section (``ur5e_rod_tip``, which the gate treats as the pushing end with
    the fingertip) pressing an object is a push, judged by push_force_limit as a real arm's TCP
    force is; the rod above it, or any other part, touching an object is a collision, judged by
    contact_force_limit (12 N). A tall or tipped object meets the rod tip while the fingertip
    pushes at half its height."""
    import mujoco

    from hardware.sim.contact import worst_push_contact, worst_robot_contact

    s = _session(cfg)
    for geom, half in (("ur5e_rod_tip", (0.004, 0.004, 0.004)), ("ur5e_rod", (0.004, 0.004, 0.004))):
        s.twin.load(_scene((0.2, 0.2), half=half))
        w = s.twin.world
        m, d = w.model, w.data
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, geom)
        assert g >= 0 and (g in w.push_tool_geoms) == (geom == "ur5e_rod_tip")
        mujoco.mj_forward(m, d)
        a = w.object_qadr["target"]
        d.qpos[a:a + 3] = d.geom_xpos[g]  # the box's centre on the geom's centre: they overlap
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        tgt = set(w.object_geoms["target"])
        touching = {int(c.geom1) for c in d.contact[: d.ncon]} | {int(c.geom2) for c in d.contact[: d.ncon]}
        assert g in touching and touching & tgt  # the geom does press the box
        push, what_p = worst_push_contact(w)
        other, what_o = worst_robot_contact(w)
        if geom == "ur5e_rod_tip":
            assert push > 0 and "target" in what_p
            assert "ur5e_rod_tip" not in what_o and "fingertip" not in what_o
        else:
            assert other > 0 and set(what_o.split(" and ")) == {"ur5e_rod", "target"}


def test_closing_a_session_before_any_scene_stops_cleanly(cfg):
    from hardware.types import RobotMode

    s = _session(cfg)
    robot = s.execution.robot
    assert robot.status().mode != RobotMode.DISCONNECTED
    s.close()  # the safe stop with no scene loaded: nothing moves, nothing raises
    assert robot.status().mode == RobotMode.DISCONNECTED
