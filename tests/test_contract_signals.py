"""Issue 31 item 3: a hung-up terminal at a prompt is the person's stop, and every command stops
the same way on Ctrl-C, SIGTERM and SIGHUP (exit 130 / 143 / 129, no traceback, the robot
stopped, the report or record flushed, no process left behind).

The subprocess tests start ``python -m tso_app`` on the twin with a small workload, wait for a
line that says it is under way, send a real signal (or close a pty's master), and look at the
exit code, stderr, the files and the processes left."""

from __future__ import annotations

import errno
import fcntl
import json
import os
import select
import signal
import subprocess
import sys
import termios
import time
from pathlib import Path

import psutil
import pytest

from tso_app.errors import Interrupted, OperatorStopped

REPO = Path(__file__).resolve().parents[1]
CODES = {signal.SIGINT: 130, signal.SIGTERM: 143, signal.SIGHUP: 129}


def _eio(prompt=""):
    raise OSError(errno.EIO, "Input/output error")


def _eof(prompt=""):
    raise EOFError


# ---- the one place that asks (tso_app.runtime.prompt) ---------------------------------------------------
@pytest.mark.parametrize("read", [_eof, _eio], ids=["EOF", "EIO"])
def test_the_end_of_input_and_a_terminal_gone_are_the_persons_stop(read):
    from tso_app.runtime.prompt import ask, go, yes

    for call in (lambda: ask("q? ", "the test prompt", read), lambda: go("go? ", "the test prompt", read),
                 lambda: yes("ok? ", "the test prompt", read)):
        with pytest.raises(OperatorStopped, match="stopped at the test prompt"):
            call()


def test_q_stops_and_other_answers_come_back():
    from tso_app.runtime.prompt import ask, go, yes

    with pytest.raises(OperatorStopped):
        ask("? ", "here", lambda p: " Q \n")
    assert ask("? ", "here", lambda p: " S \n") == "s"
    assert yes("? ", "here", lambda p: "y\n") is True and yes("? ", "here", lambda p: "q\n") is False
    go("? ", "here", lambda p: "\n")  # Enter goes
    with pytest.raises(OperatorStopped):
        go("? ", "here", lambda p: "n\n")


@pytest.mark.parametrize("exc", [KeyboardInterrupt(), Interrupted(signal.SIGHUP), OSError(errno.EBADF, "bad fd")])
def test_signals_and_other_errors_pass_through_a_prompt(exc):
    from tso_app.runtime.prompt import ask

    def read(prompt):
        raise exc

    with pytest.raises(type(exc)) as got:
        ask("? ", "here", read)
    assert got.value is exc


def test_stdin_ask_raises_eof_at_the_end_of_input(monkeypatch, capsys):
    import io

    from tso_app.cell.calibration_procedure import stdin_ask

    monkeypatch.setattr(sys, "stdin", io.StringIO("answer\n"))
    assert stdin_ask("first? ") == "answer\n"
    with pytest.raises(EOFError):
        stdin_ask("second? ")
    assert capsys.readouterr().err == "first? second? "  # the prompts on stderr, stdout kept for --json


# ---- every prompt of the app goes through it: EIO there is the person's stop ----------------------
@pytest.fixture
def fingertip_session(cfg):
    from tso_app.cell.session import build_session

    return build_session(cfg, fake=True, mode="fingertip", env="env1")


def _heuristic(session):
    from policies.agents import HeuristicAgent

    return HeuristicAgent(session.spec)


def test_eio_at_the_confirm_prompt_stops_the_run_cleanly(fingertip_session, tmp_path):
    from tso_app.runtime.app import App, RunOptions
    from tso_app.runtime.record import RunRecord

    res = App(fingertip_session, _heuristic(fingertip_session), RunOptions(episodes=2, confirm=True, verbose=False),
              RunRecord(tmp_path), confirm_input=_eio).run()
    assert res.exit_code == 0 and res.status == "stopped" and [e["outcome"] for e in res.episodes] == ["stopped"]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "stopped" and summary["exit_code"] == 0
    assert summary["fault"] == "stopped at the confirmation prompt (the terminal is gone: Input/output error)"


def test_eio_at_the_table_reset_prompt_stops_the_run_cleanly(fingertip_session):
    from tso_app.runtime.app import App, RunOptions
    from tso_app.runtime.scenarios import OperatorScenarios

    fingertip_session.scenarios = OperatorScenarios(_eio)
    res = App(fingertip_session, _heuristic(fingertip_session), RunOptions(episodes=3, verbose=False)).run()
    assert res.exit_code == 0 and res.status == "stopped" and res.episodes == []
    assert "table-reset prompt (the terminal is gone" in res.fault


def test_eio_at_the_first_motion_prompt_stops(monkeypatch):
    from tso_app.commands import run

    monkeypatch.setattr("tso_app.runtime.prompt.stdin_input", _eio)  # the default reader
    with pytest.raises(OperatorStopped, match="the first motion .the terminal is gone"):
        run._confirm_first_motion("a move")


def test_eio_at_a_check_prompt_stops_the_check(monkeypatch):
    from types import SimpleNamespace

    from tso_app.commands import check

    c = SimpleNamespace(ask=_eio, yes_static=False, yes_moving=False)
    with pytest.raises(OperatorStopped, match="step 3 .calibration. .the terminal is gone"):
        check._ask(c, "does it look right?", False, "step 3 (calibration)")


def test_eio_at_the_home_prompt_stops(monkeypatch):
    from tso_app.commands import home

    monkeypatch.setattr("tso_app.runtime.prompt.stdin_input", _eio)  # the default reader
    with pytest.raises(OperatorStopped, match="the home prompt"):
        home._ask("go?", False)
    assert home._ask("go?", True) is True  # --yes asks nothing


def test_eio_at_a_manual_calibration_pose_stops(monkeypatch):
    from tso_app.cell import calibration_procedure as proc

    with pytest.raises(OperatorStopped, match="pose 1/4 .the terminal is gone"):
        proc.visit_manual(None, 4, _eio, log=lambda s: None)
    assert proc.visit_manual(None, 4, lambda p: "q\n", log=lambda s: None) == []  # q: done, nothing captured


# ---- one signal handling for every command (tso_app.runtime.stopping, installed by the CLI) ----------------
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_every_command_gets_the_same_stop_path(sig, monkeypatch, capsys):
    """cli.main installs it around whichever command runs: the command's finally runs, the
    exit code is the signal's."""
    from types import SimpleNamespace

    from tso_app import cli

    cleaned = []

    def run(args, cfg):
        try:
            os.kill(os.getpid(), sig)
            time.sleep(1)  # the signal arrives here
            return 0
        finally:
            cleaned.append(args.command)

    stub = SimpleNamespace(run=run, add_arguments=lambda p: None)
    monkeypatch.setattr(cli, "_module", lambda name: stub)
    unhandled = []

    def guard(signum, frame):  # what the test process would do without the CLI's handler (not die)
        unhandled.append(signum)

    before = {s: signal.signal(s, guard) for s in (signal.SIGTERM, signal.SIGHUP)}
    try:
        for name in cli.COMMANDS:
            assert cli.main([name]) == CODES[sig], name
        assert {s: signal.getsignal(s) for s in before} == {s: guard for s in before}  # the handlers come back
    finally:
        for s, h in before.items():
            signal.signal(s, h)
    assert cleaned == list(cli.COMMANDS) and unhandled == []
    err = capsys.readouterr().err
    assert err.count(f"stopped by {Interrupted(sig).name}") == len(cli.COMMANDS) and "Traceback" not in err


def test_a_signal_the_caller_ignores_stays_ignored():
    """nohup: SIGHUP ignored before the CLI starts stays ignored (no exit 129 under nohup)."""
    from tso_app.runtime.stopping import hold_signals, stop_signals

    saved = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        with stop_signals():
            assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
            assert signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL
            with hold_signals():
                assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGHUP, saved)


def test_a_signal_during_a_cleanup_waits_for_it_then_counts():
    from tso_app.runtime.stopping import hold_signals

    said = []
    with pytest.raises(Interrupted) as e:
        with hold_signals(said.append, raise_after=True) as held:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)
            finished = True  # not cut short
    assert finished and held.received == signal.SIGTERM and e.value.exit_code == 143
    assert said == ["tso-app: stopping the robot safely; please wait"]


# ---- real subprocesses, real signals --------------------------------------------------------------
def _env():
    return dict(os.environ, MUJOCO_GL="egl", PYTHONPATH=str(REPO))


def _start(argv, cwd, **kw):
    kw.setdefault("stdout", subprocess.PIPE)
    kw.setdefault("stderr", subprocess.PIPE)
    kw.setdefault("stdin", subprocess.DEVNULL)
    return subprocess.Popen([sys.executable, "-m", "tso_app", *argv], env=_env(), cwd=cwd, **kw)


def _wait_for(fd: int, text: bytes, proc, timeout: float = 90.0) -> bytes:
    """Read ``fd`` until ``text`` shows up (the command is under way); returns what was read."""
    seen = b""
    deadline = time.monotonic() + timeout
    while text not in seen:
        assert time.monotonic() < deadline, f"never saw {text!r}: {seen[-2000:]!r}"
        ready, _, _ = select.select([fd], [], [], 0.1)
        if ready:
            chunk = os.read(fd, 65536)
            if not chunk:
                raise AssertionError(f"output ended before {text!r} (exit {proc.wait()}): {seen[-2000:]!r}")
            seen += chunk
    return seen


def _finish(proc, timeout=60):
    try:
        out, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
    return (out or b"").decode(errors="replace"), (err or b"").decode(errors="replace")


def _assert_all_gone(pids, timeout=10.0):
    deadline = time.monotonic() + timeout
    alive = []
    while time.monotonic() < deadline:
        alive = [p for p in pids if psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE]
        if not alive:
            return
        time.sleep(0.1)
    raise AssertionError(f"processes left behind: {[psutil.Process(p).cmdline() for p in alive]}")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_an_interrupted_check_stops_the_robot_and_its_report_says_interrupted(sig, tmp_path):
    out = tmp_path / "check"
    proc = _start(["check", "--fake", "--yes", "--out", str(out)], tmp_path)
    _wait_for(proc.stdout.fileno(), b"[3/7] calibration", proc)
    proc.send_signal(sig)
    _, err = _finish(proc)
    assert proc.returncode == CODES[sig], err
    assert f"tso-app check: stopped by {Interrupted(sig).name}" in err and "Traceback" not in err
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "interrupted" and report["passed"] is False
    assert report["note"].startswith(f"stopped by {Interrupted(sig).name} during step ")
    assert 2 <= len(report["steps"]) < 7 and all(s["passed"] for s in report["steps"])
    assert not list(out.glob(".*.tmp"))


def test_a_check_that_ends_well_says_passed_and_one_under_way_does_not(tmp_path):
    """report.json is written after each step: before the last, "running" and not passed."""
    out = tmp_path / "check"
    proc = _start(["check", "--fake", "--yes", "--out", str(out)], tmp_path)
    _wait_for(proc.stdout.fileno(), b"[5/7] home", proc)
    mid = json.loads((out / "report.json").read_text())
    _, err = _finish(proc)
    assert proc.returncode == 0, err
    assert mid["status"] == "running" and mid["passed"] is False and len(mid["steps"]) >= 4
    final = json.loads((out / "report.json").read_text())
    assert final["status"] == "passed" and final["passed"] is True and len(final["steps"]) == 7


def test_sigterm_during_calibrate_stops_the_arm_and_writes_no_calibration(tmp_path):
    cal = tmp_path / "cal.json"
    proc = _start(["calibrate", "--fake", "--poses", "12", "--out", str(cal)], tmp_path)
    _wait_for(proc.stdout.fileno(), b"pose  1:", proc)
    proc.send_signal(signal.SIGTERM)
    _, err = _finish(proc)
    assert proc.returncode == 143, err
    assert "tso-app calibrate: stopped by SIGTERM" in err and "Traceback" not in err
    assert not cal.exists() and not list(tmp_path.glob("cal_report*"))


@pytest.mark.parametrize("sig, group", [(signal.SIGINT, True), (signal.SIGTERM, False), (signal.SIGHUP, True)],
                         ids=["ctrl-c to the group", "sigterm to the parent", "sighup to the group"])
def test_an_interrupted_eval_ends_its_workers(sig, group, tmp_path):
    """Ctrl-C and a hang-up reach the whole process group (as from a terminal); SIGTERM only the
    parent (as from a service manager). Either way the workers end, quietly."""
    out = tmp_path / "eval"
    proc = _start(["eval", "--baseline", "heuristic", "--episodes", "400", "--workers", "2", "--out", str(out)],
                  tmp_path, stdout=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 90
    while not ((out / "episodes.jsonl").exists() and (out / "episodes.jsonl").stat().st_size):
        assert proc.poll() is None and time.monotonic() < deadline, "the evaluation did not start"
        time.sleep(0.05)
    children = [c.pid for c in psutil.Process(proc.pid).children(recursive=True)]
    assert len(children) >= 2  # the two workers (and multiprocessing's resource tracker)
    if group:  # a terminal signals the whole group; the workers first, so they have time to show it
        for pid in children:
            os.kill(pid, sig)
        time.sleep(1.0)
        assert proc.poll() is None
        os.killpg(proc.pid, sig)
    else:
        proc.send_signal(sig)
    _, err = _finish(proc)
    assert proc.returncode == CODES[sig], err
    assert f"tso-app eval: stopped by {Interrupted(sig).name}" in err and "Traceback" not in err
    _assert_all_gone(children)
    for line in (out / "episodes.jsonl").read_text().splitlines():
        json.loads(line)  # every line whole
    assert not (out / "row.json").exists()  # an interrupted evaluation has no row


def _controlling_pty_child():
    """In the child: a new session whose controlling terminal is stdin (the pty's slave)."""
    os.setsid()
    fcntl.ioctl(0, termios.TIOCSCTTY, 0)


@pytest.mark.parametrize("controlling", [True, False], ids=["hang-up with SIGHUP", "EIO only"])
def test_the_terminal_hanging_up_at_the_confirm_prompt(controlling, tmp_path):
    """The terminal closes (its master end) while the run waits at --confirm. As the run's
    controlling terminal, the kernel sends SIGHUP: exit 129 after the safe stop (before the fix:
    exit 1, OSError EIO from a write to the dead terminal). Not its controlling terminal, the
    read gives EIO (or the end of input): the person's stop, exit 0. Never exit 1, never
    a traceback, the summary whole."""
    master, slave = os.openpty()
    out = tmp_path / "rec"
    try:
        argv = ["run", "--fake", "--mode", "fingertip", "--baseline", "heuristic", "--episodes", "3", "--confirm",
                "--out", str(out)]
        if controlling:  # the whole terminal: stdin and stdout on it (writes after the hang-up give EIO)
            proc = _start(argv, tmp_path, stdin=slave, stdout=slave, preexec_fn=_controlling_pty_child)
        else:
            proc = _start(argv, tmp_path, stdin=slave)
        os.close(slave)
        # input() on a terminal writes its prompt to stderr, else to stdout
        seen = _wait_for((proc.stderr if controlling else proc.stdout).fileno(), b"Enter = go", proc)
    finally:
        os.close(master)  # hang up
    _, err = _finish(proc)
    err = (seen.decode(errors="replace") if controlling else "") + err
    summary = json.loads((out / "summary.json").read_text())
    assert "Traceback" not in err, err
    if controlling:
        assert proc.returncode == 129, err
        assert summary["status"] == "interrupted" and summary["exit_code"] == 129
        assert summary["fault"] == "stopped by SIGHUP"
    else:
        assert proc.returncode == 0, err
        assert summary["status"] == "stopped" and summary["exit_code"] == 0
        # the kernel answers the blocked read with EIO or with the end of input, as the hang-up races it
        assert summary["fault"] in ("stopped at the confirmation prompt (the terminal is gone: Input/output error)",
                                    "stopped at the confirmation prompt (end of input)")
    assert summary["episodes"] == 1 and summary["outcomes"]["stopped"] == 1


def test_an_evaluation_in_this_process_ends_on_ctrl_c_instead_of_going_on(cfg, monkeypatch):
    """The App stops an episode safely on Ctrl-C and returns; the evaluation must end there
    (before: the episode counted as "stopped" and the next one began)."""
    from policies.agents.heuristic import HeuristicAgent
    from tso_app.evaluation.evaluate import EvalJob, evaluate

    decide = HeuristicAgent.decide
    calls = {"n": 0}

    def interrupted_on_the_third(self, obs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise Interrupted(signal.SIGTERM)
        return decide(self, obs)

    monkeypatch.setattr(HeuristicAgent, "decide", interrupted_on_the_third)
    seen = []
    job = EvalJob(cfg, "env1", 0, "fingertip", None, "heuristic", cfg.episode.max_steps)
    with pytest.raises(Interrupted) as e:
        evaluate(job, 20, workers=1, on_episode=seen.append)
    assert e.value.exit_code == 143 and calls["n"] == 3
    assert all(s["outcome"] != "stopped" for s in seen)  # no episode recorded as stopped


def test_a_hang_up_during_the_safe_stop_after_q_still_ends_with_129(fingertip_session, tmp_path):
    """The terminal closes: the prompt reads the end of input (the person's stop), and SIGHUP
    comes while the robot is being stopped. The stop finishes; the run ends as hung up."""
    from tso_app.runtime.app import App, RunOptions
    from tso_app.runtime.record import RunRecord

    stops = []
    stop = fingertip_session.stop_robot

    def hung_up_meanwhile():
        os.kill(os.getpid(), signal.SIGHUP)
        time.sleep(0.05)
        stop()
        stops.append(True)

    fingertip_session.stop_robot = hung_up_meanwhile
    saved = signal.signal(signal.SIGHUP, lambda s, f: None)  # this test process must not die of it
    try:
        res = App(fingertip_session, _heuristic(fingertip_session), RunOptions(episodes=2, confirm=True, verbose=False),
                  RunRecord(tmp_path), confirm_input=_eof).run()
    finally:
        signal.signal(signal.SIGHUP, saved)
    assert stops == [True] and res.exit_code == 129 and res.status == "interrupted"
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["exit_code"] == 129 and summary["fault"] == "stopped by SIGHUP"
