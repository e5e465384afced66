"""Training episodes in arm mode (tso_app.cell.training): the UR5e twin's arm pushes through the
planner and the gate, the wrist camera looks, and a fault or a refused plan ends the episode
the way the training rewards say."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from policies.push import Push
from policies.training.env import R_FAIL, R_SPARSER, SingulationEnv
from tso_app import cell
from tso_app.cell.training import ArmExecutor, PerceptionSensor, arm_env, arm_session
from tso_app.cli import main


def _push_target(obs, spec, theta=0.0):
    from policies.agents.learned import resolve_push_target

    return resolve_push_target(obs, theta, 0.1, spec)[0]


def _at_home(session, cfg) -> float:
    return float(np.degrees(np.abs(session.robot.joint_positions() - cfg.robot.home_joints).max()))


def test_an_arm_episode_pushes_with_the_arm_and_looks_through_the_wrist_camera(cfg):
    spec = cell.feature_spec(cfg)
    session = arm_session(cfg, "env1", "none")
    try:
        env = arm_env(session, spec, cell.episode_settings(cfg, "env1"))
        assert isinstance(env.executor, ArmExecutor) and isinstance(env.sensor, PerceptionSensor)
        obs, fs = env.reset(5)
        assert obs.V_push_target.shape[-1] > 0 and np.isfinite(fs).all()
        before = session.twin.world.poses()["target"][:3, 3].copy()
        executions = session.robot.executions
        r = env.step(_push_target(obs, spec))
        after = session.twin.world.poses()["target"][:3, 3]
        assert session.robot.executions > executions  # the arm made the push
        assert np.linalg.norm(after[:2] - before[:2]) > 0.005  # and moved the target
        # Pinned (measured once): on env1 seed 5 this push leaves the target less crowded, short
        # of singulated: the "sparser" reward, and the episode goes on.
        assert r.reward == R_SPARSER and not r.done and not r.info["fault"], (r.reward, r.info)
        assert _at_home(session, cfg) < 0.1  # back at the observation pose for the next look
        if not r.done:
            assert r.obs is not None and np.isfinite(r.full_state).all()
    finally:
        session.close()


def test_a_protective_stop_ends_the_episode_as_a_fault_and_the_next_one_starts_home(cfg):
    from tso_app.cell.session import build_session

    spec = cell.feature_spec(cfg)
    session = build_session(cfg, fake=True, mode="arm", env="env1", robot_faults={"protective_stop_after": 0})
    session.connect()
    try:
        env = arm_env(session, spec, cell.episode_settings(cfg, "env1"))
        obs, _ = env.reset(5)
        r = env.step(_push_target(obs, spec))
        assert (r.reward, r.done, r.terminal, r.obs) == (R_FAIL, True, True, None)
        assert r.info["outcome"] == "fault" and "protective stop" in r.info["fault"]
        assert session.robot.status().protective_stop
        obs, _ = env.reset(6)  # the stop cleared, the arm home
        assert not session.robot.status().protective_stop and _at_home(session, cfg) < 0.1
        r = env.step(_push_target(obs, spec))
        assert not r.info["fault"]
    finally:
        session.close()


def test_a_plan_the_planner_refuses_ends_the_episode_as_refused_with_nothing_moved(cfg):
    spec = cell.feature_spec(cfg)
    session = arm_session(cfg, "env1", "none")
    try:
        env = arm_env(session, spec, cell.episode_settings(cfg, "env1"))
        env.reset(5)
        executions = session.robot.executions
        off_table = Push("push_target", (0.0, 0.1), (np.array([[1.5, 0.0, 0.01], [1.6, 0.0, 0.01]]),))
        r = env.step(off_table)
        assert (r.reward, r.terminal) == (R_FAIL, True) and r.info["outcome"] == "refused"
        assert r.info["refused"] and not r.info["fault"]
        assert session.robot.executions == executions
    finally:
        session.close()


def test_a_depth_fault_after_a_push_ends_the_episode_as_a_fault(cfg):
    from tso_app.runtime.perception import DepthFault

    class FailingSecondLook:
        def __init__(self, sensor):
            self.sensor, self.looks = sensor, 0

        def observe(self):
            self.looks += 1
            if self.looks > 1:
                raise DepthFault("camera: 80% of the depth image is missing")
            return self.sensor.observe()

    from policies.twin_sensing import TwinTopViewSensor

    spec = cell.feature_spec(cfg)
    twin = cell.make_twin(cfg, "fingertip", "env1")
    env = SingulationEnv(twin, spec, cell.episode_settings(cfg, "env1"), sensor=FailingSecondLook(TwinTopViewSensor(twin, spec)))
    obs, _ = env.reset(5)
    r = env.step(_push_target(obs, spec))
    assert (r.reward, r.terminal) == (R_FAIL, True)
    assert r.info["outcome"] == "fault" and "depth image is missing" in r.info["fault"]


def test_train_push_target_fine_tune_in_arm_mode_records_its_mode_and_resumes_only_in_it(tmp_path, capsys):
    from tests.conftest import REPO_ROOT

    env1 = str(REPO_ROOT / "policies" / "exported" / "tso-env1")
    w = tmp_path / "w"
    argv = ["train", "push-target", "--fine-tune", "--from-bundle", env1, "--episodes", "2", "--critic-warmup", "1",
            "--out", str(w), "--set", "episode.max_steps=2", "--log-every", "1"]
    assert main(argv + ["--mode", "arm"]) == 0
    out = capsys.readouterr().out
    assert "arm mode" in out and "ep 2/2" in out and ", fault " in out
    final = w / "push_target_ft" / "final.pt"
    assert torch.load(final, weights_only=False)["metrics"]["mode"] == "arm"
    assert torch.load(w / "push_target_ft" / "ckpt.pt", weights_only=False)["mode"] == "arm"
    rows = (w / "push_target_ft" / "curve.csv").read_text().strip().splitlines()
    assert len(rows) == 3
    assert rows[0].split(",")[-1] == "fault" and all(r.split(",")[-1] in ("0", "1") for r in rows[1:])
    # a run stopped before its end resumes in its own mode only
    final.unlink()
    assert main(argv + ["--episodes", "3", "--resume"]) == 2
    err = capsys.readouterr().err
    assert "--mode" in err and "arm mode" in err and len(err.strip().splitlines()) == 1
    assert not final.exists()


@pytest.mark.parametrize("stage", ["push-obstacle", "high-level", "data"])
def test_arm_mode_is_for_push_target_fine_tuning_only(stage, tmp_path, capsys):
    assert main(["train", stage, "--mode", "arm", "--out", str(tmp_path / "w")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("--mode: is for push-target --fine-tune") and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "w").exists()


def test_a_fingertip_fine_tune_records_its_mode_too(tmp_path):
    import dataclasses

    from policies.training import push_target
    from policies.training.push_target import FINE_TUNE
    from tests.test_training import _short_ctx

    ctx, spec, env1 = _short_ctx("env1", tmp_path / "w")
    final = push_target.fine_tune_stage(ctx, 1, env1, critic_warmup=1,
                                        settings=dataclasses.replace(FINE_TUNE, updates_per_step=1, batch=4))
    assert torch.load(final, weights_only=False)["metrics"]["mode"] == "fingertip"
    json.dumps(torch.load(final, weights_only=False)["metrics"])
