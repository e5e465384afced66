"""The UR5e twin executing planned pushes: the fingertip follows the line, objects move, a
blocked push ends at the push guard and lifts off, and past the guard (none set) in a
protective stop raised by the contact physics."""

from __future__ import annotations

import numpy as np
import pytest

from hardware.errors import ProtectiveStop
from hardware.sim.scene import ObjectSpec, SceneSpec, yaw_quat
from policies.push import Push


def _session(cfg, env="env1"):
    from tso_app.cell.session import build_session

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


def _wall_push(cfg, finger_friction=0.5):
    s = _session(cfg, env="env3")
    s.twin.load(_scene((0.21, 0.0)))
    # The finger at the objects' friction: the force then ramps through the guard's band. With the
    # twin's rubber tip (1.5) this rigid jam passes 35 and 50 N between two checks, which is a
    # protective stop (the jam the guard cannot catch, docs/sim-to-real.md).
    s.twin.world.model.geom_friction[s.twin.world.fingertip_geom, 0] = finger_friction
    # A push that drives the box into the +x wall: the finger gets blocked and the contact
    # force rises.
    plan = s.execution.plan(_line_push((0.17, 0.0), (0.25, 0.0), 0.01))
    assert plan.ok, plan.reason
    return s, plan


def test_a_jammed_push_ends_at_the_push_guard_and_the_arm_lifts_off(cfg):
    s, plan = _wall_push(cfg)
    guard, limit = cfg.safety.push_guard_force, cfg.safety.push_force_limit
    result = s.execution.execute(plan)
    g = result["guard_stop"]
    # Ended by the guard, below the protective stop's limit: no fault, the arm is usable.
    assert guard < g["force_n"] < limit and g["guard_n"] == guard
    assert g["what"] in ("fingertip and target", "ur5e_rod_tip and target")
    assert "push guard" in g["reason"] and "the push ended there" in g["reason"]
    assert 0.5 < g["retreat_s"] < plan.trajectory.duration  # the lift off and the move home were run
    st = s.robot.status()
    assert st.ok and not st.protective_stop
    # Stopped on the way (the push was planned to end 4 cm inside the wall's box), then lifted
    # off and sent home.
    pushed = plan.trajectory.times[np.array(plan.trajectory.segments) == "push"]
    assert pushed[0] < g["t_s"] < pushed[-1]
    assert np.allclose(s.robot.joint_positions(), cfg.robot.home_joints, atol=np.radians(0.2))
    assert result["final_joint_error_deg"] < 0.2
    # The box stayed on the table, pressed against the wall, not pushed through it.
    box = s.twin.world.object_pose("target")[:3, 3]
    assert 0.15 < box[0] < 0.25 and box[2] > 0
    # And the next push goes as planned.
    again = s.execution.plan(_line_push((0.0, 0.1), (0.0, 0.05), 0.01))
    assert again.ok, again.reason
    assert "guard_stop" not in s.execution.execute(again)


def test_with_no_guard_a_jammed_push_is_a_protective_stop(cfg):
    import dataclasses

    s, plan = _wall_push(cfg)
    s.robot.settings = dataclasses.replace(s.robot.settings, push_guard_force=None)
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


def test_the_push_guard_must_be_below_the_protective_limit(cfg):
    import dataclasses

    from tso_app.cell import twin_robot_settings

    good = twin_robot_settings(cfg)
    assert good.push_guard_force == cfg.safety.push_guard_force < good.push_force_limit
    for bad in (good.push_force_limit, good.push_force_limit + 1, 0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="push_guard_force"):
            dataclasses.replace(good, push_guard_force=bad)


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


def test_a_guard_stop_the_arm_cannot_lift_off_from_is_a_fault():
    """The execution lifts off after a guard stop through the planner and the gate like any
    motion: a retreat they refuse, or a driver that guards the lift too, is a fault (the arm
    holds where it stopped, for a person to look), never a motion past the gate."""
    from hardware.errors import HardwareFault
    from hardware.types import GuardStop, JointTrajectory
    from tso_app.runtime.execution import ArmExecution
    from tso_app.motion.plan import PlanResult

    home = np.zeros(6)
    push = JointTrajectory([0.0, 1.0, 2.0], [home, home + 0.1, home], ["approach", "push", "return"])
    lift = JointTrajectory([0.0, 1.0], [home + 0.05, home], ["lift", "return"])

    class Robot:
        def __init__(self, guard_the_lift: bool):
            self.moves, self.guard_the_lift, self.last_guard_stop = [], guard_the_lift, None

        def execute(self, traj):
            self.moves.append(traj.segments)
            first = len(self.moves) == 1
            self.last_guard_stop = GuardStop(0.7, 41.0, 35.0, "fingertip and obstacle_2") \
                if first or self.guard_the_lift else None
            return home + 0.05 if self.last_guard_stop else traj.positions[-1]

    class Planner:
        def __init__(self, ok: bool):
            self.ok, self.asked = ok, []

        def plan_retreat(self, q_now, q_home):
            self.asked.append((q_now.copy(), q_home.copy()))
            if not self.ok:
                return PlanResult.refused("gate", ["tool 3 mm below the table at t = 0.10 s"], "arm", trajectory=lift)
            return PlanResult(True, "", "", "arm", lift)

    plan = PlanResult(True, "", "", "arm", push)
    robot, planner = Robot(False), Planner(True)
    ex = ArmExecution(robot, planner, home)
    out = ex.execute(plan)
    assert ex.last_retreat is lift  # what the record saves as the step's retreat
    assert robot.moves == [push.segments, lift.segments]
    assert np.array_equal(planner.asked[0][0], home + 0.05) and np.array_equal(planner.asked[0][1], home)
    assert out["guard_stop"]["force_n"] == 41.0 and out["final_joint_error_deg"] == 0.0
    assert out["guard_stop"]["retreat_s"] == 1.0
    robot, planner = Robot(False), Planner(False)
    with pytest.raises(HardwareFault, match=r"push guard: 41.0 N \(20 ms mean\) between fingertip and obstacle_2 at "
                                            r"t = 0.70 s \(guard 35 N\).*cannot lift off from there: refused \(gate\): "
                                            r"tool 3 mm below the table"):
        ArmExecution(robot, planner, home).execute(plan)
    assert robot.moves == [push.segments]  # nothing moved after the refusal
    robot = Robot(True)
    with pytest.raises(HardwareFault, match="the lift off was stopped too"):
        ArmExecution(robot, Planner(True), home).execute(plan)


def test_the_console_line_of_a_guarded_push_says_it_ended_early():
    from tso_app.runtime.report import step_status

    guarded = {"executed": True, "execution": {"guard_stop": {"force_n": 41.3, "guard_n": 35.0}}}
    assert step_status(guarded, False) == "moved; ended early at 41 N (push guard 35 N), lifted off"
    assert step_status({"executed": True, "execution": {"duration": 3.0}}, False) == "moved"
    assert step_status({"refused": "refused (gate): x"}, False) == "refused (gate): x"
    assert step_status({}, True) == "planned only"


def test_an_episode_counts_its_guarded_pushes():
    from types import SimpleNamespace

    from tso_app.runtime.app import App, Episode, RunOptions

    results = iter([{"duration": 3.0}, {"duration": 2.0, "guard_stop": {"force_n": 40.0, "guard_n": 35.0}},
                    {"duration": 2.5, "guard_stop": {"force_n": 38.0, "guard_n": 35.0}}])
    app = App.__new__(App)  # only what execute() reads
    app.opt = RunOptions(episodes=1, verbose=False)
    app.session = SimpleNamespace(execution=SimpleNamespace(execute=lambda plan: next(results)))
    app.episode = Episode(index=0, seed=7)
    assert "guard_stops" not in app.episode.to_dict()
    for _ in range(3):
        app.episode.step_log = {"timings_ms": {}}
        app.execute()
    assert app.episode.guard_stops == 2 and app.episode.to_dict()["guard_stops"] == 2


def test_a_guarded_step_records_the_lift_off_it_ran_beside_its_plan():
    from types import SimpleNamespace

    from hardware.types import JointTrajectory
    from tso_app.runtime.report import StepReport
    from tso_app.runtime.run_types import Episode

    home = np.zeros(6)
    push = JointTrajectory([0.0, 1.0, 2.0], [home, home + 0.1, home], ["approach", "push", "return"])
    lift = JointTrajectory([0.0, 1.0], [home + 0.05, home], ["lift", "return"])
    saved = {}

    class Record:
        def step_file(self, step, suffix):
            return f"episode_000/step_{step:02d}_{suffix}"

        def arrays(self, rel, **arrays):
            saved[rel] = arrays

    report = StepReport(SimpleNamespace(execution=SimpleNamespace(last_retreat=lift)), Record(), print, False)
    episode = Episode(index=0, seed=7)
    episode.plan = SimpleNamespace(trajectory=push)
    report._trajectories(episode, {"step": 3, "plan": {}, "execution": {"guard_stop": {"force_n": 40.0}}})
    assert sorted(saved) == ["episode_000/step_03_retreat.npz", "episode_000/step_03_trajectory.npz"]
    r = saved["episode_000/step_03_retreat.npz"]
    assert np.array_equal(r["times"], lift.times) and list(r["segments"]) == ["lift", "return"]
    assert np.array_equal(saved["episode_000/step_03_trajectory.npz"]["positions"], push.positions)
    saved.clear()  # a push the guard did not end has no retreat file, whatever the execution last ran
    report._trajectories(episode, {"step": 4, "plan": {}, "execution": {"duration": 2.0}})
    assert sorted(saved) == ["episode_000/step_04_trajectory.npz"]
