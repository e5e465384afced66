"""The cell seam of 5/9: drivers from one registry with typed settings, a session on any
drivers, drivers that check their own preconditions, primitives from one registry, walls as
cell geometry, and one outcome rule shared by the app and the training environment."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from hardware.errors import DriverUnavailable, MotionRefused
from hardware.types import JointTrajectory


# ---- the driver registry ----------------------------------------------------------------------
def test_drivers_are_chosen_by_name_with_their_own_settings(cfg):
    from hardware import factory
    from tso_app import cell

    assert set(factory.CAMERAS) == {"twin", "realsense"} and set(factory.ROBOTS) == {"twin", "ur5e"}
    with pytest.raises(DriverUnavailable, match="unknown camera driver 'kinect'; choose one of twin, realsense"):
        factory.make_camera("kinect", None)
    with pytest.raises(TypeError, match="takes TwinRobotSettings"):
        factory.make_robot("twin", cell.twin_camera_settings(cfg), twin=cell.make_twin(cfg, "arm"))
    rs = cell.camera_settings(cfg, "realsense")
    assert (rs.serial, rs.fps, rs.depth_min, rs.depth_max, rs.timeout_s) == (cfg.camera.serial, cfg.camera.fps,
                                                                             cfg.camera.depth_min, cfg.camera.depth_max,
                                                                             cfg.camera.timeout_s)
    robot = cell.robot_settings(cfg, "twin")
    assert robot.force_limit == cfg.safety.contact_force_limit and robot.settle_time == cfg.sim.settle_time
    assert robot.limits.max_speed == pytest.approx(math.radians(cfg.safety.max_joint_speed_deg_s))


def test_the_twin_camera_applies_the_configured_depth_range(cfg):
    from tso_app.cell import make_twin, twin_camera_settings
    from hardware.sim.camera import TwinCamera

    twin = make_twin(cfg, "arm")
    twin.new_scene("env1", 0)
    near = TwinCamera(twin, replace(twin_camera_settings(cfg), depth_max=0.6))
    depth = near.capture().depth
    near.stop()
    assert depth.max() <= 0.6 and (depth == 0).mean() > 0.5  # the table at ~0.66 m reads "no reading"


class FakeRemoteRobot:
    """Stands in for a robot driver that is not the twin (as the UR5e driver over the UR
    controller emulator will be): it takes only its settings."""

    def __init__(self, settings):
        self.settings = settings
        self.q = np.asarray(settings.home, float)

    def connect(self):
        pass

    def status(self):
        from hardware.types import RobotMode, RobotStatus

        return RobotStatus(True, RobotMode.IDLE)

    def joint_positions(self):
        return self.q.copy()

    def flange_pose(self):
        from hardware.ur5e.dh import fk_dh

        return fk_dh(self.q)

    def execute(self, trajectory):
        self.q = trajectory.positions[-1].copy()
        return self.q

    def stop(self):
        pass

    def disconnect(self):
        pass


class FakeRemoteSettings:
    def __init__(self, home):
        self.home = home


def test_a_twin_camera_can_stand_beside_a_robot_that_is_not_the_twin(cfg, monkeypatch):
    """The seam 7/9 needs: a twin camera looking at the twin's world while another driver
    moves the arm (there, the UR5e driver over ur-rtde to the controller emulator)."""
    from hardware import factory
    from hardware.sim.camera import TwinCamera
    from tso_app.cell import drivers
    from tso_app.cell.session import build_session

    # Adding a driver: one DriverEntry in hardware.factory, one settings function registered
    # under its name in tso_app.cell.drivers (and its config keys); nothing else.
    monkeypatch.setitem(factory.ROBOTS, "remote", factory.DriverEntry(
        "remote", f"{__name__}:FakeRemoteSettings", f"{__name__}:FakeRemoteRobot", False, "test"))
    monkeypatch.setitem(drivers.ROBOT_SETTINGS, "remote", lambda c: FakeRemoteSettings(c.robot.home_joints))
    session = build_session(cfg, fake=False, mode="arm", env="env1", robot="remote", camera="twin",
                            ask=lambda prompt: "")
    assert isinstance(session.robot, FakeRemoteRobot) and isinstance(session.camera, TwinCamera)
    assert session.twin is not None and session.description == "robot remote, camera twin"


def test_the_calibration_of_a_real_cell_is_required(cfg, monkeypatch):
    from tso_app.errors import BadInput
    from tso_app.cell.session import _calibration

    with pytest.raises(BadInput, match=r"\[calibration\] file: the real cell needs a calibration file"):
        _calibration(cfg, real=True, path=None)
    assert _calibration(cfg, real=False, path=None).source == "twin ground truth"


# ---- a driver checks its own preconditions --------------------------------------------------------
@pytest.fixture
def twin_robot(cfg):
    from tso_app.cell.session import build_session

    s = build_session(cfg, fake=True, mode="arm", env="env1")
    s.connect()
    s.begin_episode("env1", 0, 0, 1)
    return s


def _move(q0, q1, seconds=2.0, n=50):
    t = np.linspace(0.0, seconds, n)
    u = (1 - np.cos(np.pi * t / seconds)) / 2  # at rest at both ends
    return JointTrajectory(t, q0 + u[:, None] * (q1 - q0), ["transfer"] * n)


@pytest.mark.parametrize("what, make, expect", [
    ("not from the measured joints", lambda q: _move(q + np.radians([3, 0, 0, 0, 0, 0]), q), "first point is 3.00 deg"),
    ("too fast", lambda q: _move(q, q + np.radians([40, 0, 0, 0, 0, 0]), seconds=0.3), "joint speed"),
    ("not at rest at the start", lambda q: JointTrajectory([0, 0.1, 0.2], [q, q + 0.1, q + 0.2]), "acceleration"),
    ("a jump", lambda q: JointTrajectory([0, 0.5, 1.0, 20.0], [q, q, q + np.radians([0, 0, 30, 0, 0, 0]),
                                                                q + np.radians([0, 0, 30, 0, 0, 0])]), "joint jump"),
    ("non-finite", lambda q: JointTrajectory([0, 1.0], [q, np.full(6, np.nan)]), "non-finite"),
    ("outside the joint range", lambda q: _move(q, np.r_[q[:5], 6.5], seconds=60), "joint limit"),
])
def test_the_twin_robot_refuses_what_breaks_its_own_limits(twin_robot, what, make, expect):
    robot = twin_robot.robot
    q = robot.joint_positions()
    with pytest.raises(MotionRefused, match=expect):
        robot.execute(make(q))
    np.testing.assert_array_equal(robot.joint_positions(), q)  # nothing moved


def test_the_twin_robot_runs_a_trajectory_within_its_limits(twin_robot):
    robot = twin_robot.robot
    q = robot.joint_positions()
    end = robot.execute(_move(q, q + np.radians([5, -3, 4, 0, 0, 2]), seconds=2.0))
    np.testing.assert_allclose(end, q + np.radians([5, -3, 4, 0, 0, 2]), atol=np.radians(0.2))


# ---- primitives from one registry ----------------------------------------------------------------
def test_every_primitive_is_one_registry_entry_with_its_own_module():
    import policies.primitives as P

    assert list(P.REGISTRY) == ["push_target", "push_obstacle", "slide"]
    for name, prim in P.REGISTRY.items():
        assert prim.name == name and getattr(P, f"_{name}").PRIMITIVE is prim
        assert callable(prim.valid) and callable(prim.visual_state) and callable(prim.push)


def test_a_new_primitive_is_one_entry_that_agents_and_records_pick_up(monkeypatch, cfg, tmp_path):
    """What the slide entry shows: a primitive is its module and its registry line. Here a
    test-only 'nudge' (a 1 cm push-target) is offered by the random agent and recorded."""
    import json

    import policies.primitives as P
    from policies.primitives.base import ALWAYS_VALID, ActionSpace, Primitive
    from policies.primitives.push_target import push_target

    nudge = Primitive("nudge", ("theta",), lambda spec: ActionSpace(("theta",), ("rad",), np.array([-math.pi]),
                                                                       np.array([math.pi])),
                      ALWAYS_VALID, lambda obs: obs.V_push_target,
                      lambda obs, action, spec: push_target(obs, action[0], spec.push_target_distance[0], spec))
    monkeypatch.setitem(P.REGISTRY, "nudge", nudge)
    from tso_app.cli import main

    out = tmp_path / "rec"
    assert main(["run", "--fake", "--mode", "fingertip", "--baseline", "random", "--episodes", "3", "--seed", "4",
                 "--out", str(out)]) in (0, 4)
    steps = [json.loads(x) for x in (out / "steps.jsonl").read_text().splitlines()]
    assert any(s["decision"]["primitive"] == "nudge" for s in steps)
    assert all("nudge" in s["decision"]["valid"] for s in steps)


def test_an_env1_bundle_runs_in_a_walled_cell_without_offering_slide(cfg):
    """TSO-walls-2 of 8/9: the Env-1 bundle (two primitives) in Env-3's walled cell."""
    from tso_app.cell.agents import make_agent
    from tso_app.cell.session import build_session

    session = build_session(cfg, fake=True, mode="fingertip", env="env3")
    agent, _ = make_agent(cfg, session.spec, None, None)
    assert set(agent.primitives) == {"push_target", "push_obstacle"}
    chosen = []
    for seed in range(12):
        session.begin_episode("env3", seed, 0, 1)
        obs = session.perception.observe().obs
        assert obs.walls and obs.wall_distances is not None
        d = agent.decide(obs)
        assert d.valid["slide"] is False
        chosen.append(d.primitive)
    # Pinned (measured once): the bundle's choices on env3 seeds 0..11 in the walled cell.
    assert chosen == ["push_target"] * 7 + ["push_obstacle"] + ["push_target"] * 4


def test_walls_are_the_cells_geometry(cfg):
    from tso_app.config import apply_overrides
    from tso_app.cell.session import build_session

    plain = build_session(cfg, fake=True, mode="fingertip", env="env1")
    plain.begin_episode("env1", 0, 0, 1)
    assert not plain.perception.observe().obs.walls and not plain.twin.world.wall_geoms
    walled_cfg = apply_overrides(cfg, "table.walls", True)
    walled = build_session(walled_cfg, fake=True, mode="fingertip", env="env1")
    walled.begin_episode("env1", 0, 0, 1)
    assert walled.perception.observe().obs.walls and len(walled.twin.world.wall_geoms) == 4


# ---- one outcome rule ------------------------------------------------------------------------------
def test_eval_and_train_evaluate_agree_episode_by_episode(cfg):
    from policies.agents import HeuristicAgent
    from policies.training.evaluate import evaluate as train_evaluate
    from tso_app.cell import episode_settings, feature_spec, make_twin
    from tso_app.evaluation.evaluate import EvalJob, evaluate
    from policies.training.env import SingulationEnv

    job = EvalJob(cfg, "env1", 0, "fingertip", None, "heuristic", cfg.episode.max_steps)
    app_entries, _, _ = evaluate(job, 8, workers=1)
    spec = feature_spec(cfg)
    env = SingulationEnv(make_twin(cfg, "fingertip", "env1"), spec, episode_settings(cfg))
    res = train_evaluate(env, HeuristicAgent(spec), 8, seed0=0, log=None)
    assert [(e["outcome"], e["actions"]) for e in app_entries] == \
        [(e["outcome"], e["actions"]) for e in res["per_episode"]]


def test_the_outcome_rule_orders_its_causes():
    from policies.outcome import StepFacts, episode_outcome

    base = dict(actions=3, max_steps=15)
    assert episode_outcome(StepFacts(**base, start_collision=True, fell=True)).outcome == "collision"
    assert episode_outcome(StepFacts(**base, refused="r", fell=True)).outcome == "refused"
    assert episode_outcome(StepFacts(**base, fell=True, target_visible=False)).outcome == "fell"
    assert episode_outcome(StepFacts(**base, target_visible=False)).outcome == "lost"
    assert episode_outcome(StepFacts(**base, target_on_table=False, singulated_visual=True)).outcome == "fell"
    both = dict(base, singulated_visual=False, singulated_ground_truth=True)
    assert episode_outcome(StepFacts(**both)).outcome == "singulated"
    assert episode_outcome(StepFacts(**both), "visual") is None
    assert episode_outcome(StepFacts(actions=15, max_steps=15, singulated_visual=False)).outcome == "timeout"
    assert episode_outcome(StepFacts(actions=14, max_steps=15, singulated_visual=False)) is None


def test_an_invalid_primitive_is_a_step_that_moves_nothing(cfg):
    """The paper's rule, in the app and in training alike: the step counts, nothing moves."""
    from policies.agents.base import Decision
    from policies.push import Invalid
    from tso_app.runtime.app import App, RunOptions
    from tso_app.cell.session import build_session

    class AlwaysInvalid:
        name = "invalid"

        def decide(self, obs):
            return Decision("push_obstacle", (0.0,), Invalid("push_obstacle", "nothing tall"), {}, {})

    s = build_session(cfg, fake=True, mode="fingertip", env="env1")
    res = App(s, AlwaysInvalid(), RunOptions(episodes=1, max_steps=4, success="ground_truth", verbose=False,
                                             attention_outcomes=())).run()
    assert res.episodes[0]["outcome"] == "timeout" and res.episodes[0]["actions"] == 4
