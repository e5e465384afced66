"""Every way out of a run reaches the safe state with the record whole, and each exit code
means one thing (issue 5/9 section 2)."""

from __future__ import annotations

import errno
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tso_app.cli import main

REPO = Path(__file__).resolve().parents[1]


def _fingertip(*extra):
    return ["run", "--fake", "--mode", "fingertip", "--baseline", "heuristic", *extra]


class StopCountingSession:
    """Wraps a session: counts stop_robot calls (the safe stop must reach the robot)."""

    def __init__(self, session):
        self._s = session
        self.stops = 0

    def stop_robot(self):
        self.stops += 1
        self._s.stop_robot()

    def __getattr__(self, name):
        return getattr(self._s, name)


@pytest.fixture
def fingertip_session(cfg):
    from tso_app.cell.session import build_session

    return StopCountingSession(build_session(cfg, fake=True, mode="fingertip", env="env1"))


def test_an_internal_error_still_stops_the_robot_and_writes_the_summary(tmp_path, capsys, monkeypatch):
    from policies.agents.heuristic import HeuristicAgent

    def broken(self, obs):
        raise ZeroDivisionError("a bug in the agent")

    monkeypatch.setattr(HeuristicAgent, "decide", broken)
    out = tmp_path / "rec"
    rc = main(_fingertip("--out", str(out)))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1
    assert "Traceback" in "\n".join(err) and err[-1] == f"tso-app run: internal error; run record: {out}"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "error" and summary["exit_code"] == 1
    assert "ZeroDivisionError" in summary["fault"]


def test_the_app_stops_the_robot_on_an_internal_error(fingertip_session, tmp_path):
    from tso_app.runtime.app import App, RunOptions
    from tso_app.runtime.record import RunRecord

    class Broken:
        name = "broken"

        def decide(self, obs):
            raise RuntimeError("boom")

    app = App(fingertip_session, Broken(), RunOptions(episodes=2, verbose=False), RunRecord(tmp_path))
    with pytest.raises(RuntimeError) as e:
        app.run()
    assert fingertip_session.stops >= 1 and e.value.run_dir == str(tmp_path)
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "error"


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGHUP, 129), (signal.SIGINT, 130)])
def test_a_signal_stops_safely_with_its_exit_code(sig, code, tmp_path):
    out = tmp_path / "rec"
    env = dict(os.environ, MUJOCO_GL="egl", PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "tso_app", *_fingertip("--episodes", "200", "--out", str(out))],
                            env=env, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not ((out / "steps.jsonl").exists() and (out / "steps.jsonl").stat().st_size):
            assert proc.poll() is None and time.monotonic() < deadline, "the run did not start"
            time.sleep(0.05)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, err
    name = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM", signal.SIGHUP: "SIGHUP"}[sig]
    assert f"stopped by {name}" in err and "Traceback" not in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["exit_code"] == code
    assert summary["fault"] == f"stopped by {name}"
    for line in (out / "steps.jsonl").read_text().splitlines():
        json.loads(line)  # every line whole


def test_a_second_ctrl_c_during_the_safe_stop_does_not_cut_it_short(fingertip_session, tmp_path):
    from tso_app.runtime.app import App, RunOptions
    from tso_app.runtime.record import RunRecord

    class SlowStop(StopCountingSession):
        finished = False

        def stop_robot(self):
            os.kill(os.getpid(), signal.SIGINT)  # the person presses Ctrl-C again, now
            time.sleep(0.05)
            super().stop_robot()
            self.finished = True

    class Interrupting:
        name = "interrupting"

        def decide(self, obs):
            raise KeyboardInterrupt

    session = SlowStop(fingertip_session._s)
    res = App(session, Interrupting(), RunOptions(episodes=1, verbose=False), RunRecord(tmp_path)).run()
    assert session.finished and res.exit_code == 130
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "interrupted"


def _swallowing(sig):
    """What numpy does when a signal arrives inside one of its comparison callbacks: the
    signal's exception is dropped, and a TypeError of its own is raised in its place."""
    try:
        os.kill(os.getpid(), sig)
        time.sleep(0.5)  # the handler runs here
    except KeyboardInterrupt:
        pass
    raise TypeError("Cannot compare structured arrays unless they have a common dtype")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_a_library_turned_into_another_error_still_stops_with_its_exit_code(fingertip_session, tmp_path, sig):
    """Issue 31 (loaded run I): SIGINT inside np.unique ended in exit 1, "internal error"."""
    from tso_app.runtime.app import App, RunOptions
    from tso_app.runtime.record import RunRecord
    from tso_app.runtime.stopping import stop_signals

    class Swallowing:
        name = "swallowing"

        def decide(self, obs):
            _swallowing(sig)

    with stop_signals():
        res = App(fingertip_session, Swallowing(), RunOptions(episodes=2, verbose=False), RunRecord(tmp_path)).run()
    assert res.exit_code == 128 + sig and res.status == "interrupted" and fingertip_session.stops >= 1
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["exit_code"] == 128 + sig
    assert [json.loads(line)["outcome"] for line in (tmp_path / "episodes.jsonl").read_text().splitlines()] == ["stopped"]


def test_a_signal_a_library_turned_into_another_error_is_the_commands_stop(monkeypatch, capsys):
    """Outside the App too (a command's own code): the CLI exits 143, no traceback; a bug with
    no signal before it stays exit 1, and the record of the signal does not outlive the command."""
    import importlib

    from tso_app import cli

    calls = []

    def run(args, cfg):
        calls.append(1)
        if len(calls) == 1:
            _swallowing(signal.SIGTERM)
        raise TypeError("a bug")

    monkeypatch.setattr(importlib.import_module(cli.COMMANDS["bench"][0]), "run", run)
    assert cli.main(["bench"]) == 143
    err = capsys.readouterr().err
    assert "stopped by SIGTERM" in err and "Traceback" not in err
    assert cli.main(["bench"]) == 1
    assert "internal error" in capsys.readouterr().err


def test_ctrl_d_at_the_confirm_prompt_means_quit(fingertip_session):
    from tso_app.runtime.app import App, RunOptions

    def eof(prompt):
        raise EOFError

    res = App(fingertip_session, _heuristic(fingertip_session), RunOptions(episodes=2, confirm=True, verbose=False),
              confirm_input=eof).run()
    assert res.exit_code == 0 and res.status == "stopped" and [e["outcome"] for e in res.episodes] == ["stopped"]
    assert fingertip_session.stops >= 1


def _heuristic(session):
    from policies.agents import HeuristicAgent

    return HeuristicAgent(session.spec)


@pytest.mark.parametrize("answer", ["q", EOFError])
def test_the_operator_can_stop_at_the_table_reset_prompt(fingertip_session, answer):
    from tso_app.runtime.app import App, RunOptions
    from tso_app.runtime.scenarios import OperatorScenarios

    prompts = []

    def ask(prompt):
        prompts.append(prompt)
        if answer is EOFError:
            raise EOFError
        return answer

    fingertip_session._s.scenarios = OperatorScenarios(ask)
    res = App(fingertip_session, _heuristic(fingertip_session), RunOptions(episodes=3, verbose=False)).run()
    assert res.exit_code == 0 and res.status == "stopped" and res.episodes == []
    assert len(prompts) == 1 and "reset the table" in prompts[0] and "1/3" in prompts[0]


def test_a_full_disk_leaves_valid_json_and_exits_3(tmp_path, capsys, monkeypatch):
    from tso_app.runtime import record

    real = record._write_file
    calls = {"n": 0}

    def filling_up(f, data):
        calls["n"] += 1
        if calls["n"] > 12:  # the disk is full from the 13th write on
            raise OSError(errno.ENOSPC, "No space left on device")
        real(f, data)

    monkeypatch.setattr(record, "_write_file", filling_up)
    out = tmp_path / "rec"
    rc = main(_fingertip("--episodes", "3", "--out", str(out)))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 3, err
    assert calls["n"] > 12  # the disk did fill up during the run
    assert any("No space left on device" in line for line in err) and not any("Traceback" in x for x in err)
    for p in out.rglob("*"):
        assert not p.name.endswith(".tmp"), p  # no temporary file left
        if p.is_file() and p.suffix != ".jsonl":  # a .jsonl may hold no line yet
            assert p.stat().st_size > 0, p
        if p.suffix == ".json":
            json.loads(p.read_text())
        if p.suffix == ".jsonl":
            for line in p.read_text().splitlines():
                json.loads(line)


def test_exit_codes_are_documented_in_the_readme():
    text = (REPO / "README.md").read_text()
    for code in ("`0`", "`1`", "`2`", "`3`", "`4`", "`130`", "`143`", "`129`"):
        assert code in text, code


# A setting that refuses every twin scene (the target must show more pixels than any does) is
# the person's input: one line naming the key, exit 2, not a traceback.
_NO_SCENE = ("--set", "features.min_target_pixels=4000")


def _no_scene_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert re.search(r"\[features\] min_target_pixels = 4000: no env1 scene can be drawn for seed \d+ with it "
                     r"\(the target never shows that many pixels: 50 of 50 attempts refused", lines[0]), lines[0]
    return lines[0]


def test_a_setting_that_refuses_every_scene_ends_a_run_as_bad_input(tmp_path, capsys):
    out = tmp_path / "rec"
    rc = main(_fingertip("--episodes", "1", "--out", str(out), *_NO_SCENE))
    line = _no_scene_line(capsys.readouterr().err)
    assert rc == 2 and line.endswith(f"; run record: {out}")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "bad input" and summary["exit_code"] == 2
    assert summary["fault"] in line and summary["episodes"] == 0


def test_a_setting_that_refuses_every_scene_is_bad_input_outside_a_run(tmp_path, capsys):
    # Training generates its scenes without the App: the CLI names the key all the same.
    rc = main(["train", "data", "--episodes", "1", "--out", str(tmp_path / "w"), *_NO_SCENE])
    assert rc == 2
    _no_scene_line(capsys.readouterr().err)


def test_the_scene_generator_says_which_setting_refused_its_scenes():
    import pickle

    from hardware.sim.scenes import GeneratorSettings, SceneGenerationError, generate_scene
    from tso_app import cell
    from tso_app.config import load_config

    cfg = load_config(None)
    with pytest.raises(SceneGenerationError) as e:
        generate_scene("env1", 3, cell.cell_spec(cfg), GeneratorSettings(min_target_pixels=100_000, max_attempts=3))
    err = e.value
    assert (err.env, err.seed, err.setting, err.refused, len(err.reasons)) == ("env1", 3, "min_target_pixels", 3, 3)
    back = pickle.loads(pickle.dumps(err))  # as it comes back from an eval worker
    assert (back.setting, back.reasons, str(back)) == (err.setting, err.reasons, str(err))
    bad = cell.scene_generation_input(cfg, back)
    assert bad.exit_code == 2 and bad.field == "[features] min_target_pixels" and bad.value == "200"
    # Refusals by the draws' physics name no setting: those stay internal errors.
    physics = SceneGenerationError("env1", 3, ["target flipped", "target off the table", "target shows 90 pixels"])
    assert physics.setting is None and cell.scene_generation_input(cfg, physics) is None
    singulated = SceneGenerationError("env2", 5, ["target already singulated"] * 2 + ["target flipped"])
    assert cell.scene_generation_input(cfg, singulated).field == "[episode] d_sing"
