"""The application on the twin: the state table, run records, evaluation and fault handling."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tso_app.cli import main
from tso_app.runtime.states import TRANSITIONS, Event, State

WORKING = (State.CONNECT, State.HOME, State.OBSERVE, State.DECIDE, State.PLAN, State.CONFIRM, State.EXECUTE, State.CHECK)


# ---- the state table ------------------------------------------------------------------------
def test_every_working_state_reaches_fault_and_fault_ends_in_safe_stop():
    for s in WORKING:
        assert TRANSITIONS[(s, Event.FAULT)] == State.FAULT
        assert TRANSITIONS[(s, Event.QUIT)] == State.SAFE_STOP
    assert TRANSITIONS[(State.FAULT, Event.OK)] == State.SAFE_STOP
    assert not any(s == State.SAFE_STOP for (s, _e) in TRANSITIONS)  # terminal


def test_every_state_is_reachable_from_connect():
    seen, todo = {State.CONNECT}, [State.CONNECT]
    while todo:
        s = todo.pop()
        for (a, _e), b in TRANSITIONS.items():
            if a == s and b not in seen:
                seen.add(b)
                todo.append(b)
    assert seen == set(State)


def test_main_loop_order():
    """The nominal step: OBSERVE -> DECIDE -> PLAN -> CONFIRM -> EXECUTE -> CHECK -> OBSERVE."""
    s, path = State.OBSERVE, []
    for _ in range(6):
        s = TRANSITIONS[(s, Event.OK)]
        path.append(s)
    assert path == [State.DECIDE, State.PLAN, State.CONFIRM, State.EXECUTE, State.CHECK, State.OBSERVE]


# ---- runs -----------------------------------------------------------------------------------
def _last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def test_fingertip_run_writes_a_complete_record(tmp_path, capsys):
    out = tmp_path / "rec"
    rc = main(["run", "--fake", "--mode", "fingertip", "--episodes", "2", "--seed", "0", "--baseline", "heuristic",
               "--out", str(out), "--json"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    res = _last_json(captured.out)
    assert set(res) == {"episodes", "success_rate", "mean_actions", "std_actions", "outcomes", "run_dir", "status"}
    assert res["status"] == "done"
    assert res["episodes"] == 2 and sum(res["outcomes"].values()) == 2
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 2 and summary["fault"] == ""
    steps = [json.loads(line) for line in (out / "steps.jsonl").read_text().splitlines()]
    episodes = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert len(episodes) == 2
    assert len(steps) == sum(e["actions"] for e in episodes)
    for s in steps:
        assert s["decision"]["primitive"] in ("push_target", "push_obstacle", "slide")
        assert "plan" in s and "timings_ms" in s
        assert (out / f"episode_{s['episode']:03d}" / f"step_{s['step']:02d}_push.png").exists()
        assert (out / f"episode_{s['episode']:03d}" / f"step_{s['step']:02d}_V_push_target.png").exists()
    assert (out / "episode_000" / "episode.gif").exists()
    assert (out / "config.toml").exists() and (out / "calibration.json").exists()


def test_existing_record_folder_is_never_overwritten(tmp_path, capsys):
    out = tmp_path / "rec"
    out.mkdir()
    (out / "mine.txt").write_text("keep me")
    rc = main(["run", "--fake", "--mode", "fingertip", "--baseline", "heuristic", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "refusing to overwrite" in err[0]
    assert (out / "mine.txt").read_text() == "keep me"


def test_explicit_missing_policy_is_bad_input(tmp_path, capsys):
    rc = main(["run", "--fake", "--mode", "fingertip", "--policy", str(tmp_path / "nope"), "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "manifest.json" in err[0]


# ---- evaluation -----------------------------------------------------------------------------
def test_eval_is_reproducible_and_writes_episode_lines(tmp_path, capsys):
    args = ["eval", "--env", "env1", "--episodes", "3", "--seed", "5", "--baseline", "random", "--workers", "1", "--json"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    a = _last_json(capsys.readouterr().out)
    assert main(args) == 0
    b = _last_json(capsys.readouterr().out)
    assert a == b
    assert set(a) == {"env", "policy", "protocol", "episodes", "success_rate", "mean_actions", "std_actions", "outcomes"}
    lines = [json.loads(x) for x in (tmp_path / "a" / "episodes.jsonl").read_text().splitlines()]
    assert sorted(x["scene_seed"] for x in lines) == [5, 6, 7]
    for x in lines:
        assert x["outcome"] in a["outcomes"] and x["final_nearest_obstacle_distance"] >= 0


# ---- the App directly: dry run, confirm, Ctrl-C --------------------------------------------
@pytest.fixture
def fingertip_session(cfg):
    from tso_app.cell.session import build_session

    return build_session(cfg, fake=True, mode="fingertip", env="env1")


def _heuristic(session):
    from policies.agents import HeuristicAgent

    return HeuristicAgent(session.spec)


def test_dry_run_never_moves(fingertip_session):
    from tso_app.runtime.app import App, RunOptions

    s = fingertip_session
    app = App(s, _heuristic(s), RunOptions(episodes=1, seed=1, dry_run=True, verbose=False))
    s.twin.new_scene("env1", 1)
    before = {n: s.twin.world.object_pose(n) for n in s.twin.world.object_names}
    res = app.run()
    after = {n: s.twin.world.object_pose(n) for n in s.twin.world.object_names}
    assert res.episodes[0]["outcome"] == "dry_run" and res.exit_code == 0
    assert all(np.allclose(before[n], after[n]) for n in before)


def test_confirm_skip_then_quit(fingertip_session):
    from tso_app.runtime.app import App, RunOptions

    s = fingertip_session
    answers = iter(["s", "q"])
    app = App(s, _heuristic(s), RunOptions(episodes=1, seed=1, confirm=True, verbose=False),
              confirm_input=lambda prompt: next(answers))
    res = app.run()
    assert res.episodes[0]["outcome"] == "stopped"
    assert ("CONFIRM", "skip") in app.trace and app.trace[-1] == ("CONFIRM", "quit")


def test_ctrl_c_stops_and_flushes_the_record(fingertip_session, tmp_path):
    from tso_app.runtime.app import App, RunOptions
    from tso_app.runtime.record import RunRecord

    class Interrupting:
        name = "interrupting"

        def decide(self, obs):
            raise KeyboardInterrupt

    rec = RunRecord(tmp_path)
    res = App(fingertip_session, Interrupting(), RunOptions(episodes=3, verbose=False), rec).run()
    assert res.exit_code == 130 and res.interrupted
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["outcomes"]["stopped"] == 1 and summary["fault"] == "stopped by Ctrl-C"


# ---- faults in the arm-mode twin --------------------------------------------------------------
@pytest.mark.parametrize("fault, expect, code", [
    ("camera_timeout", "no frame", 3),
    ("depth_holes", "depth image is missing", 3),
    ("target_hidden", "target not visible", 4),  # a person must look: exit 4, not a hardware fault
    ("ik_refusal", "not reachable", 4),
    ("protective_stop", "protective stop", 3),
    ("disconnect", "connection", 3),
])
def test_fault_ends_in_safe_state(fault, expect, code, tmp_path, capsys):
    out = tmp_path / "rec"
    rc = main(["run", "--fake", "--fault", fault, "--baseline", "heuristic", "--seed", "0", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == code
    assert len(err) == 1 and expect in err[0] and "Traceback" not in err[0]
    summary = json.loads((out / "summary.json").read_text())
    assert expect in summary["fault"] and summary["exit_code"] == code
    assert summary["episodes"] == 1
    if code == 3:  # ended through FAULT -> SAFE_STOP
        assert ["FAULT", "ok"] in summary["trace"] and summary["status"] == "fault"
    else:  # the episode ended, and the run stopped for a person to look
        assert summary["trace"][-1] == ["DONE", "attention"] and summary["status"] == "attention"
    assert (out / "episodes.jsonl").read_text().strip()


def test_viewer_without_a_display_is_bad_input(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    rc = main(["run", "--fake", "--viewer", "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--viewer" in err[0] and "display" in err[0]
    assert not (tmp_path / "r").exists()


def test_confirm_needs_a_terminal(tmp_path, capsys, monkeypatch):
    import io

    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    rc = main(["run", "--fake", "--confirm", "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--confirm" in err[0]


def test_arm_run_leaves_a_browsable_record(tmp_path, capsys):
    """`run --fake` (arm mode, rendered wrist D415, mink plans) end to end on one episode."""
    out = tmp_path / "rec"
    rc = main(["run", "--fake", "--episodes", "1", "--seed", "1", "--baseline", "heuristic", "--out", str(out), "--json"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    res = _last_json(captured.out)
    assert res["episodes"] == 1 and res["run_dir"] == str(out)
    ep = out / "episode_000"
    steps = [json.loads(line) for line in (out / "steps.jsonl").read_text().splitlines()]
    # Seed 1 with the heuristic: every push planned and executed (measured: 7 steps, singulated),
    # so each step's trajectory and tracking are in the record.
    assert len(steps) >= 3 and all(s["plan"]["ok"] for s in steps), [s["plan"].get("reason") for s in steps]
    for s in steps:
        k = s["step"]
        for name in ("rgb.png", "depth.png", "heightmap.png", "V_push_target.png", "push.png"):
            assert (ep / f"step_{k:02d}_{name}").exists(), name
        assert s["plan"]["mode"] == "arm"
        traj = np.load(ep / f"step_{k:02d}_trajectory.npz")
        assert traj["positions"].shape[1] == 6 and len(traj["times"]) == len(traj["segments"]) > 10
        assert s["execution"]["fingertip_tracking"]["max_m"] < 0.001
    assert (ep / "episode.gif").exists()
    assert f"record in {out}" in captured.err  # with --json, stdout holds only the result line


def test_a_look_that_loses_the_target_is_kept_in_the_record(tmp_path, capsys, monkeypatch):
    """The episode ends lost, and the record holds the camera's colour and depth images of the
    look that lost the target (there are no features to draw), beside the steps before it."""
    import policies.features as features
    from policies.mask import TargetNotVisible

    real, calls = features.observe_rgbd, []

    def second_look_loses(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise TargetNotVisible("target mask has 0 pixels, fewer than min_target_pixels=200")
        return real(*a, **k)

    monkeypatch.setattr(features, "observe_rgbd", second_look_loses)
    out = tmp_path / "rec"
    rc = main(["run", "--fake", "--mode", "fingertip", "--episodes", "1", "--seed", "0", "--baseline", "heuristic",
               "--out", str(out), "--json", "--set", 'sim.fingertip_camera="render"'])
    captured = capsys.readouterr()
    assert rc == 4, captured.err  # a lost target stops the run for a person to look
    assert _last_json(captured.out)["outcomes"]["lost"] == 1
    ep = out / "episode_000"
    assert (ep / "step_00_heightmap.png").exists() and (ep / "step_00_push.png").exists()
    assert (ep / "step_01_rgb.png").stat().st_size > 1000 and (ep / "step_01_depth.png").exists()
    assert not (ep / "step_01_heightmap.png").exists()
