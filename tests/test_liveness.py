"""The main loop checks in (hardware.liveness) while it waits at a prompt and while it runs an
episode, so that a driver feeding its controller's watchdog (the UR5e's RTDE watchdog) keeps
feeding it exactly while the app is alive.

Liveness is sampled from a second thread, as the driver's kicker reads it. The bounds are
generous against what load can do: a prompt checks in every WAIT_S (0.2 s), so a busy host
adds only its scheduling delay (tens of ms) to that; the episode's longest step between two
check-ins is one uninterruptible call (a PNG encoded, a frame rendered: ~0.15 s on an idle
host, 0.46 s measured at a load average of 7 on two cores), against FRESH_S (1 s). A prompt or
a loop that stops checking in gives gaps as long as its wait (1.5 s) or its episode (seconds).
"""

from __future__ import annotations

import errno
import io
import os
import sys
import threading
import time
import traceback

import pytest

from hardware import liveness

_REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_CODE = tuple(os.path.join(_REPO, p) + os.sep for p in ("tso_app", "hardware", "policies", "calibration"))


class _Sampler:
    """since_check_in(), every 5 ms from a thread of its own, while the with-block runs; the
    block starts fresh (checked in). ``where``: the main thread's innermost frame of this
    project at the largest sample (the step that went longest without checking in)."""

    def __init__(self) -> None:
        self.samples: list[float] = []
        self.where = ""
        self._main = threading.get_ident()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._done.is_set():
            gap = liveness.since_check_in()
            if gap > max(self.samples, default=0.1):
                self.where = self._main_frame()
            self.samples.append(gap)
            time.sleep(0.005)

    def _main_frame(self) -> str:
        frame = sys._current_frames().get(self._main)
        for f in reversed(traceback.extract_stack(frame)):
            if f.filename.startswith(_CODE):
                return f"{os.path.relpath(f.filename, _REPO)}:{f.lineno} ({f.name})"
        return "?"

    def __enter__(self) -> _Sampler:
        liveness.check_in()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._done.set()
        self._thread.join()


def _later(seconds: float, fn, *args) -> threading.Thread:
    t = threading.Thread(target=lambda: (time.sleep(seconds), fn(*args)), daemon=True)
    t.start()
    return t


@pytest.fixture(params=["pipe", "pty"])
def terminal(request, monkeypatch):
    """sys.stdin on a pipe or on a pty's slave; returns the fd that types into it."""
    if request.param == "pipe":
        read_fd, write_fd = os.pipe()
    else:
        write_fd, read_fd = os.openpty()  # master, slave (canonical mode: a line at a time)
    stdin = open(read_fd, "r", closefd=True)
    monkeypatch.setattr(sys, "stdin", stdin)
    yield write_fd
    stdin.close()
    try:
        os.close(write_fd)
    except OSError:
        pass


def test_a_prompt_waiting_for_its_answer_keeps_the_main_loop_fresh(terminal, capsys):
    from tso_app.runtime.prompt import ask

    t0 = time.monotonic()
    typed = _later(1.5, os.write, terminal, b"s\n")
    with _Sampler() as s:
        answer = ask("go? ", "the test prompt")  # the default reader: stdin, the prompt on stdout
    waited = time.monotonic() - t0
    typed.join()
    assert answer == "s" and waited >= 1.5
    assert capsys.readouterr().out == "go? "
    assert len(s.samples) > 50  # the sampler ran all along the wait
    assert max(s.samples) < 0.5, f"the main loop went {max(s.samples):.2f} s without checking in, at {s.where}"


def test_lines_typed_ahead_are_answers_to_the_next_prompts(terminal):
    """Read past Python's buffer: a second line that came in the same write is the next
    prompt's answer at once (a select() on the descriptor alone would wait for more input)."""
    from tso_app.runtime.prompt import ask

    os.write(terminal, "first\nsëcond\n".encode())
    guard = threading.Timer(5.0, os.write, (terminal, b"\n"))  # a hang guard: one more line after 5 s
    guard.start()
    t0 = time.monotonic()
    try:
        assert [ask("1? ", "here"), ask("2? ", "here")] == ["first", "sëcond"]
        assert time.monotonic() - t0 < 4.0, "the second answer waited for more input"
    finally:
        guard.cancel()


def test_the_end_of_input_and_a_terminal_gone_still_stop_at_a_prompt(monkeypatch):
    from tso_app.errors import OperatorStopped
    from tso_app.runtime.prompt import ask, stderr_input

    read_fd, write_fd = os.pipe()
    monkeypatch.setattr(sys, "stdin", open(read_fd, "r"))
    _later(0.5, os.close, write_fd)
    with pytest.raises(OperatorStopped, match=r"^stopped at here \(end of input\)$"):
        ask("? ", "here", stderr_input)
    read_fd, write_fd = os.pipe()
    monkeypatch.setattr(sys, "stdin", open(read_fd, "r"))
    os.write(write_fd, b"y\n")

    def hung_up(fd, n):  # what reading a terminal that hung up answers
        raise OSError(errno.EIO, os.strerror(errno.EIO))

    monkeypatch.setattr("tso_app.runtime.prompt.os.read", hung_up)
    with pytest.raises(OperatorStopped, match=r"^stopped at here \(the terminal is gone: "):
        ask("? ", "here")


def test_a_stream_without_a_descriptor_is_read_as_before(monkeypatch, capsys):
    from tso_app.runtime.prompt import ask, stderr_input

    monkeypatch.setattr(sys, "stdin", io.StringIO("Y\n"))
    assert ask("? ", "here", stderr_input) == "y"
    assert capsys.readouterr().err == "? "


def test_a_run_on_the_twin_checks_in_well_within_fresh_s(cfg, tmp_path):
    """One arm-mode episode on the twin, with its record (images, trajectories: every file
    fsync'd): observe, decide, plan, the servo loop, the record, the move home."""
    from policies.agents import HeuristicAgent
    from tso_app.runtime.app import App, RunOptions
    from tso_app.runtime.record import RunRecord
    from tso_app.cell.session import build_session

    session = build_session(cfg, fake=True, mode="arm", env="env1")
    app = App(session, HeuristicAgent(session.spec), RunOptions(episodes=1, seed=3, max_steps=2, verbose=False),
              RunRecord(tmp_path))
    with _Sampler() as s:
        res = app.run()
    assert res.exit_code == 0 and res.episodes[0]["actions"] >= 1
    assert any(state == "EXECUTE" for state, _ in app.trace)  # the arm moved
    gap = max(s.samples)
    assert gap < liveness.FRESH_S, f"the main loop went {gap:.2f} s without checking in, at {s.where}"


@pytest.mark.ur_emulator
def test_the_ur5e_driver_checks_in_every_servo_cycle(cfg):
    """A 3 s motion through the real ur-rtde client against the UR controller emulator: the
    servo loop is the main loop's, and a kicker of the RTDE watchdog reads it as alive
    throughout (a stalled cycle is itself a fault, long before FRESH_S)."""
    import dataclasses

    import numpy as np

    from hardware.sim.ur_controller import start_emulator
    from hardware.ur5e.driver import UR5eRobot
    from tso_app.cell import ur5e_settings, ur_emulator_settings
    from ur_helpers import smooth_move

    with start_emulator(ur_emulator_settings(cfg)):
        robot = UR5eRobot(dataclasses.replace(ur5e_settings(cfg), host="127.0.0.1"))
        robot.connect()
        try:
            q0 = robot.joint_positions()
            q1 = q0 + np.radians([10, 0, 0, 0, 0, 0])
            with _Sampler() as s:
                robot.execute(smooth_move(q0, q1, 3.0))
            q_end = robot.joint_positions()
        finally:
            robot.disconnect()
    assert np.max(np.abs(q_end - q1)) < np.radians(0.5)  # it moved the 10 degrees planned
    assert len(s.samples) > 100
    gap = max(s.samples)
    assert gap < liveness.FRESH_S, f"the servo loop went {gap:.2f} s without checking in, at {s.where}"
