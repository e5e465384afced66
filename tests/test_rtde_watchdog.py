"""The RTDE watchdog from the app's side: ``tso-app run --fake --rtde`` in a process of its own
(its UR controller emulator in another), the app frozen with SIGSTOP in the middle of its first
push. The controller must stop on its own, as a real one would with a host that is gone, and
the app, let go again, must notice and end safely.

Judged in controller time: the emulator's cycle log and a second RTDE receive client of the
test's own (its own recipe), never the host's wall clock."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

HOST = "127.0.0.1"
REPO_ROOT = Path(__file__).resolve().parents[1]


def _side():
    from hardware.sim.ur_controller.settings import Ports
    from hardware.sim.ur_controller.side_channel import SideChannel, SideChannelError

    side = SideChannel(HOST, Ports().side, timeout_s=5.0)
    return side, SideChannelError


def _wait(condition, timeout: float, what: str, proc: subprocess.Popen):
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        assert proc.poll() is None, f"the app ended (exit {proc.returncode}) before {what}"
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.005)


@pytest.mark.ur_emulator
def test_the_app_frozen_mid_push_is_stopped_by_the_rtde_watchdog_and_ends_safely(tmp_path):
    import rtde_receive

    from hardware.sim.ur_controller.settings import CONTROL_PERIOD_S as P
    from hardware.ur5e.codes import RuntimeState
    from ur_helpers import keep_forever
    from tso_app.config import load_config

    watchdog_hz = load_config(None).robot.watchdog_hz
    out = tmp_path / "r"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO_ROOT)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    err_path = tmp_path / "stderr.txt"
    with open(err_path, "wb") as err:
        app = subprocess.Popen([sys.executable, "-m", "tso_app", "run", "--fake", "--rtde", "--baseline", "heuristic",
                                "--seed", "2", "--out", str(out)], stdout=subprocess.DEVNULL, stderr=err, env=env,
                               cwd=str(REPO_ROOT))
    side, SideChannelError = _side()
    other = None
    try:
        def serving():
            try:
                return side.state()
            except SideChannelError:
                return None

        _wait(lambda: (st := serving()) is not None and st["program_running"], 120.0, "the control script", app)
        # A client of the test's own, beside the app's two: its own recipe, 100 Hz.
        other = rtde_receive.RTDEReceiveInterface(HOST, 100.0, ["timestamp", "actual_qd", "runtime_state"])
        # Mid-push: the app's first motion (the push) has streamed servoj for 0.6 s of
        # controller time, and still does.
        first = _wait(lambda: (st := side.state())["reference_mode"] == "servo" and st["time"], 120.0, "the push", app)
        _wait(lambda: (st := side.state())["time"] > first + 0.6 and st["reference_mode"] == "servo", 30.0,
              "0.6 s into the push", app)
        stops_before = side.state()["watchdog"]["stops"]  # (one between motions is restarted by the next)
        os.kill(app.pid, signal.SIGSTOP)
        t_frozen = side.state()["time"]
        samples = []  # the second client's view, in controller time
        while side.state()["time"] < t_frozen + 2.0:
            samples.append((other.getTimestamp(), other.getRuntimeState(), float(np.max(np.abs(other.getActualQd())))))
            time.sleep(0.005)
        log = side.log(t_frozen - 2.0)
        st = side.state()
        os.kill(app.pid, signal.SIGCONT)
        rc = app.wait(120.0)
    finally:
        if app.poll() is None:
            os.kill(app.pid, signal.SIGCONT)
            app.kill()
            app.wait()
        side.close()
        if other is not None:
            other.disconnect()
            keep_forever(other)
    # The main loop's last check-in: the servo loop checks in every cycle, right after the
    # cycle's servoJ went out, so it is the last input package the controller got before the
    # freeze (the app sends nothing while it is frozen, and the log was read before SIGCONT).
    t = np.asarray(log["time"])
    packages = np.asarray(log["packages"])
    running = np.asarray(log["running"])
    i_last = int(np.nonzero(np.diff(packages))[0][-1]) + 1
    assert running[i_last] and t[-1] - t[i_last] > 1.5  # nothing came for the rest of the freeze
    i_stop = i_last + int(np.argmax(~running[i_last:]))
    assert not running[i_stop], "the program never stopped"
    assert log["command"][i_last] == 11  # a servoj: the freeze came mid-stream
    t_last = t[i_last]
    # Within 1 s (the kicker's check-in window) plus two watchdog periods of it, read by the
    # second client: not playing, and the joints at rest.
    stopped = [s for s in samples if s[1] != RuntimeState.PLAYING and s[2] < math.radians(0.5)]
    assert stopped, f"the program still played (or the arm moved) 2 s after the freeze: {samples[-1]}"
    t_rest = stopped[0][0]
    assert all(s[1] != RuntimeState.PLAYING and s[2] < math.radians(0.5) for s in samples if s[0] >= t_rest)
    bound = 1.0 + 2.0 / watchdog_hz
    assert t_rest - t_last <= bound, (t_rest - t_last, bound)
    assert st["watchdog"]["stops"] == stops_before + 1 and st["messages"][-1].startswith("RTDE watchdog")
    print(f"watchdog stop {t[i_stop] - t_last:.3f} s after the last servo package; at rest (second client) "
          f"{t_rest - t_last:.3f} s after it (controller time); the watchdog counted "
          f"{np.sum(np.minimum(np.asarray(log['wall_s'])[i_last:i_stop + 1], P)):.3f} s")
    # Let go, the app notices and ends in the safe state, with the whole record.
    err_lines = err_path.read_text().strip().splitlines()
    assert rc == 3, err_lines[-5:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "fault" and ["FAULT", "ok"] in summary["trace"]
    assert (out / "run.json").is_file() and (out / "steps.jsonl").is_file()
    fault_lines = [x for x in err_lines if x.startswith("tso-app")]
    assert len(fault_lines) == 1 and "RTDE watchdog" in fault_lines[0], err_lines
    print(fault_lines[0])


# ---- the driver's kicker: fed while the main loop checks in, not after --------------------------

@pytest.fixture
def emulator():
    from hardware.sim.ur_controller import start_emulator
    from tso_app.cell import ur_emulator_settings
    from tso_app.config import load_config

    with start_emulator(ur_emulator_settings(load_config(None))) as emu:
        yield emu


@pytest.mark.ur_emulator
def test_the_kicker_feeds_the_watchdog_only_while_the_main_loop_checks_in(emulator):
    """Armed at connect. Checking in every 0.1 s keeps the script playing; a main loop that
    stops checking in stops the kicks, and the watchdog stops the script within 1 s plus two
    watchdog periods (in the time the emulator's watchdog counts). The next motion restarts
    the script, re-arms the watchdog and says so (``last_watchdog_stop``)."""
    import dataclasses

    from hardware import liveness
    from hardware.sim.ur_controller.settings import CONTROL_PERIOD_S as P
    from hardware.types import RobotMode
    from hardware.ur5e.driver import UR5eRobot
    from tso_app.cell import ur5e_settings
    from tso_app.config import load_config
    from ur_helpers import smooth_move

    side = emulator.side
    robot = UR5eRobot(dataclasses.replace(ur5e_settings(load_config(None)), host=HOST))
    hz = robot.settings.watchdog_hz
    liveness.check_in()
    robot.connect()
    try:
        st = side.state()
        assert st["watchdog"]["armed"] == {
            "input_int_register_0": {"min_frequency": hz, "action": "stop", "silent_s": pytest.approx(0.0, abs=0.1)}}
        t_end = st["time"] + 2.0
        while (t_ci := side.state()["time"]) < t_end:  # controller time read before each check-in
            liveness.check_in()
            time.sleep(0.1)
        st = side.state()
        assert st["program_running"] and st["watchdog"]["stops"] == 0, st["messages"]
        # The main loop is stuck from here (t_ci was read just before its last check-in).
        deadline = time.monotonic() + 20.0
        while side.state()["program_running"]:
            assert time.monotonic() < deadline, "the control script kept playing without check-ins"
            time.sleep(0.01)
        st = side.state()
        assert st["watchdog"]["stops"] == 1 and st["messages"][-1].startswith("RTDE watchdog")
        log = side.log(t_ci - P / 2)
        t, running, wall = np.asarray(log["time"]), np.asarray(log["running"]), np.asarray(log["wall_s"])
        i_stop = int(np.argmax(~running))
        uncounted = float(np.sum(P - np.minimum(wall[:i_stop + 1], P)))  # the emulator's loop catching up
        assert t[i_stop] - t_ci <= 1.0 + 2.0 / hz + uncounted, (t[i_stop] - t_ci, uncounted)
        print(f"stopped {t[i_stop] - t_ci:.3f} s (controller time) after the last check-in, {uncounted:.3f} s of it "
              f"not counted (the emulator's loop catching up)")
        # Between motions this is no fault: the status says so, and the next motion restarts it.
        status = robot.status()
        assert status.ok and status.mode == RobotMode.IDLE and "RTDE watchdog stopped" in status.message
        q0 = robot.joint_positions()
        robot.execute(smooth_move(q0, q0 + np.radians([3, 0, 0, 0, 0, 0]), 0.5))
        wd = robot.last_watchdog_stop
        assert wd is not None and wd.feed_gap_s > 1.0 / hz and "restarted" in wd.message
        st = side.state()
        assert st["programs_started"] == 2 and st["program_running"] and st["commands"]["set_watchdog"] == 2
        assert "input_int_register_0" in st["watchdog"]["armed"]
        robot.execute(smooth_move(robot.joint_positions(), q0, 0.5))
        assert robot.last_watchdog_stop is None  # fed all along this time
    finally:
        robot.disconnect()


def test_a_safety_question_after_a_watchdog_stop_between_motions_restarts_the_script(emulator):
    """A main loop busy for longer than the kicker's window between motions (a long render, say)
    lets the watchdog stop the script; asking the controller's safety limits then restarts it,
    as a motion would, instead of failing as a stopped script (check step 4 after step 3)."""
    import dataclasses

    from hardware import liveness
    from hardware.ur5e.driver import UR5eRobot
    from tso_app.cell import ur5e_settings
    from tso_app.config import load_config

    side = emulator.side
    robot = UR5eRobot(dataclasses.replace(ur5e_settings(load_config(None)), host=HOST))
    liveness.check_in()
    robot.connect()
    try:
        started = side.state()["programs_started"]
        deadline = time.monotonic() + 20.0
        while side.state()["program_running"]:  # no check-ins: the kicks stop, then the script
            assert time.monotonic() < deadline, "the control script kept playing without check-ins"
            time.sleep(0.01)
        liveness.check_in()
        q = robot.joint_positions()
        assert robot.joints_within_safety_limits(q) is True
        assert robot.last_watchdog_stop is not None and "restarted" in robot.last_watchdog_stop.message
        st = side.state()
        assert st["program_running"] and st["programs_started"] == started + 1
        assert robot.pose_within_safety_limits([0.4, 0.0, 0.3, 3.14159, 0.0, 0.0]) is True
        assert side.state()["programs_started"] == started + 1  # running now: asked as it is
    finally:
        robot.disconnect()


# ---- the driver's book: was it the watchdog? ---------------------------------------------------
class _Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


@pytest.fixture
def book(monkeypatch):
    from hardware.ur5e import watchdog

    clock = _Clock()
    monkeypatch.setattr(watchdog.time, "monotonic", clock)
    feeder = watchdog.WatchdogFeeder(10.0, kick=lambda: True, running=lambda: True, may_kick=lambda: False)
    feeder.armed()
    return feeder, clock


def test_a_script_stopped_without_a_lapse_is_not_the_watchdogs(book):
    # Stop on the pendant (or anything but the watchdog): fed every 50 ms throughout, so the
    # driver must not restart the script by itself.
    feeder, clock = book
    for running in [True] * 30 + [False] * 5:
        clock.t += 0.05
        feeder.fed()
        feeder.seen(running)
    assert not feeder.fired
    # A lapse the watchdog forgave (the script read running for 1.5 s after it) is forgotten.
    feeder.armed()
    clock.t += 0.3
    feeder.fed()
    for running in [True] * 30 + [False] * 3:
        clock.t += 0.05
        feeder.fed()
        feeder.seen(running)
    assert not feeder.fired


def test_a_stale_running_reading_after_a_lapse_does_not_hide_the_watchdogs_stop(book):
    """Issue 32's open bug: under load the data package read just after a lapse still said
    "running" (the controller had stopped the script, its package saying so not yet read), the
    book forgot the lapse, the next reading "stopped" looked like the pendant's Stop, and the
    next motion was refused instead of restarting the script."""
    feeder, clock = book
    clock.t += 0.05
    feeder.fed()
    feeder.seen(True)
    clock.t += 0.4  # nothing sent for 0.4 s: the 10 Hz watchdog stops the script
    feeder.fed()
    clock.t += 0.01
    feeder.seen(True)  # stale
    clock.t += 0.02
    feeder.fed()
    feeder.seen(False)
    assert feeder.fired and feeder.fired_gap_s == pytest.approx(0.4)



def test_after_a_lapse_a_running_reading_is_trusted_only_once_it_is_late_enough(book):
    feeder, clock = book
    clock.t += 0.05
    feeder.fed()
    feeder.seen(True)
    assert not feeder.lapse_pending
    clock.t += 0.3  # silent now: pending before the next feed, too
    assert feeder.lapse_pending
    feeder.fed()
    clock.t += 0.05
    feeder.seen(True)  # maybe stale
    assert feeder.lapse_pending
    for _ in range(12):  # fed and read running for 0.6 s after it: the watchdog forgave it
        clock.t += 0.05
        feeder.fed()
        feeder.seen(True)
    assert not feeder.lapse_pending and not feeder.fired


def test_a_motion_or_a_question_after_a_lapse_reads_the_controller_again_until_it_says_stopped(monkeypatch):
    """Loaded run K: the package read just after the watchdog stopped the script still said
    "running", the safety question went to a stopped script, and that was a fault. The driver
    now reads again while the book says the feeding lapsed, and restarts the script it then
    reads stopped."""
    from types import SimpleNamespace

    from hardware.ur5e import driver

    monkeypatch.setattr(driver.time, "sleep", lambda s: None)
    readings = iter([True, True, True, False, False])
    fake = SimpleNamespace(_state=lambda: SimpleNamespace(program_running=next(readings)),
                           _watchdog=SimpleNamespace(lapse_pending=True))
    assert driver.UR5eRobot._state_after_lapse(fake).program_running is False
    readings = iter([True, False])
    fake._watchdog.lapse_pending = False  # no lapse: the first reading is trusted
    assert driver.UR5eRobot._state_after_lapse(fake).program_running is True
