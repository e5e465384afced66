"""The UR5e driver survives its link: ur-rtde runs in a process of its own (``hardware.ur5e.link``),
and whatever happens to it or to the controller, the app ends in the safe state (exit 3, a whole
record). The app runs as a process of its own here, so that a crash of it is a failed test, not
a crashed test run. ``tests/scripts/link_survival.py`` runs each case 5 times."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hardware import liveness
from hardware.errors import RobotDisconnected
from hardware.types import RobotMode
from ur_helpers import listening, smooth_move, wait_for

pytestmark = pytest.mark.ur_emulator

ROOT = Path(__file__).resolve().parents[1]
HOST = "127.0.0.1"
PUSHED_M = 0.002  # an object this far from where it was when the servo stream began: mid-push
RUN_TIMEOUT_S = 300.0


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(x) for x in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def _emulator_pid(app: subprocess.Popen, timeout: float) -> int:
    """The pid of the UR controller emulator the app started (a child of it)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and app.poll() is None:
        for pid in _children(app.pid):
            try:
                if b"hardware.sim.ur_controller" in Path(f"/proc/{pid}/cmdline").read_bytes():
                    return pid
            except OSError:
                pass
        time.sleep(0.05)
    raise AssertionError(f"the app (exit {app.poll()}) started no emulator within {timeout:.0f} s")


def _side_channel(timeout: float):
    from hardware.sim.ur_controller import SideChannel, SideChannelError
    from hardware.sim.ur_controller.settings import Ports

    port = Ports().side
    deadline = time.monotonic() + timeout
    while True:
        try:
            side = SideChannel(HOST, port)
            side.state()
            return side
        except (OSError, SideChannelError):
            assert time.monotonic() < deadline, "the emulator's side channel never answered"
            time.sleep(0.1)


def _wait_mid_push(side, timeout: float) -> dict:
    """Until an object moves while the controller follows a servo stream; that state."""
    deadline = time.monotonic() + timeout
    start = None
    while time.monotonic() < deadline:
        st = side.state()
        if st["reference_mode"] != "servo":
            start = None
        else:
            where = {k: np.asarray(v["qpos_base"][:3]) for k, v in st["objects"].items()}
            start = start or where
            if any(np.linalg.norm(where[k] - start[k]) > PUSHED_M for k in where if k in start):
                return st
        time.sleep(0.01)
    raise AssertionError(f"no push within {timeout:.0f} s")


def run_with_emulator_fault(out: Path, fault: str, seconds: float = 0.0) -> dict:
    """``run --fake --rtde`` as a process of its own; mid-push its emulator is frozen (SIGSTOP)
    for ``seconds`` then continued (fault "freeze"), or killed (fault "kill"). What happened:
    the app's exit code, its stderr, when the fault came (wall time from the start) and how long
    the app took after it."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    t0 = time.monotonic()
    app = subprocess.Popen([sys.executable, "-m", "tso_app", "run", "--fake", "--rtde", "--baseline", "heuristic",
                            "--seed", "2", "--episodes", "1", "--out", str(out)],
                           cwd=str(ROOT), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        emu = _emulator_pid(app, 120.0)
        side = _side_channel(60.0)
        try:
            _wait_mid_push(side, 180.0)
        except Exception as e:  # noqa: BLE001 - the app ended (or never pushed): say how
            app.wait(30.0)
            raise AssertionError(f"no push to fault ({type(e).__name__}: {e}); the app: exit {app.poll()}, stderr "
                                 f"{app.stderr.read().decode(errors='replace')[-2000:]}") from None
        finally:
            side.close()
        at = time.monotonic()
        if fault == "kill":
            os.kill(emu, signal.SIGKILL)
        else:
            os.kill(emu, signal.SIGSTOP)
            time.sleep(seconds)
            os.kill(emu, signal.SIGCONT)
        _, err = app.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if app.poll() is None:
            app.kill()
            app.communicate()
    return {"rc": app.returncode, "stderr": err.decode(errors="replace"), "fault_at_s": at - t0,
            "after_s": time.monotonic() - at}


def whole_record_problems(out: Path) -> list[str]:
    """What is wrong with the record folder of a run that ended in a fault ([] if nothing)."""
    problems = []
    try:
        summary = json.loads((out / "summary.json").read_text())
        if summary.get("status") != "fault":
            problems.append(f"summary.json says {summary.get('status')!r}, not 'fault'")
    except (OSError, ValueError) as e:
        problems.append(f"summary.json: {e}")
    for f in sorted(out.rglob("*.json")) + sorted(out.rglob("*.jsonl")):
        lines = f.read_text().splitlines() if f.suffix == ".jsonl" else [f.read_text()]
        for i, line in enumerate(lines):
            try:
                json.loads(line)
            except ValueError as e:
                problems.append(f"{f.relative_to(out)} line {i + 1}: {e}")
    if not (out / "run.json").exists():
        problems.append("no run.json")
    return problems


@pytest.mark.parametrize("fault,seconds", [("freeze", 3.0), ("freeze", 10.0), ("kill", 0.0)],
                         ids=["frozen_3s", "frozen_10s", "killed"])
def test_a_frozen_or_killed_controller_mid_push_ends_in_exit_3_with_a_whole_record(tmp_path, fault, seconds):
    out = tmp_path / "r"
    res = run_with_emulator_fault(out, fault, seconds)
    err = res["stderr"].strip().splitlines()
    assert res["rc"] == 3, res
    assert whole_record_problems(out) == []
    # One line on stderr naming the lost controller (ur-rtde's own prints go to stdout).
    assert err and "UR5e at 127.0.0.1" in err[-1] and "connect again" in err[-1], err


# ---- the ur-rtde process itself ------------------------------------------------------------------
@pytest.fixture
def emu_robot():
    from hardware.sim.ur_controller import start_emulator
    from hardware.ur5e.driver import UR5eRobot
    from tso_app.cell import ur5e_settings, ur_emulator_settings
    from tso_app.config import load_config

    cfg = load_config(None)
    with start_emulator(ur_emulator_settings(cfg)) as emu:
        emu.side.load_scene(emu.side.scene(), joints=cfg.robot.home_joints)
        robot = UR5eRobot(ur5e_settings(cfg, host=HOST))
        try:
            yield emu, robot
        finally:
            robot.disconnect()


def _when_moved(emu, q0, action, angle_deg: float = 2.0) -> threading.Thread:
    def watch():
        from hardware.sim.ur_controller import SideChannel

        side = SideChannel(emu.host, emu.settings.ports.side)
        deadline = time.monotonic() + 20.0
        try:
            while time.monotonic() < deadline:
                if abs(side.state()["joints"][0] - q0[0]) > math.radians(angle_deg):
                    action()
                    return
                time.sleep(0.005)
        finally:
            side.close()

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    return t


def _gone(pid: int) -> bool:
    """The process ended and was reaped (no zombie left)."""
    return not Path(f"/proc/{pid}").exists()


def test_the_ur_rtde_process_killed_by_sigsegv_during_a_call_is_robot_disconnected(emu_robot):
    emu, robot = emu_robot
    robot.connect()
    pid = robot._link.pid
    assert pid != os.getpid() and not _gone(pid)
    q0 = robot.joint_positions()
    fired = []
    thread = _when_moved(emu, q0, lambda: (fired.append(time.monotonic()), os.kill(pid, signal.SIGSEGV)))
    with pytest.raises(RobotDisconnected, match=r"UR5e at 127\.0\.0\.1: the ur-rtde process died during servoJ "
                                                r"cycle \(killed by SIGSEGV\)"):
        robot.execute(smooth_move(q0, q0 + np.radians([20, 0, 0, 0, 0, 0]), 3.0))
    raised = time.monotonic()
    thread.join()
    assert fired and raised - fired[0] < 3.0  # a cycle's deadline is 0.5 s; the reaping is bounded too
    assert _gone(pid)
    assert robot.status().mode == RobotMode.DISCONNECTED
    robot.connect()  # a fresh ur-rtde process
    assert robot._link.pid != pid and robot.status().ok


def test_a_lost_link_kills_the_ur_rtde_process_so_it_cannot_stop_the_next_sessions_script(emu_robot):
    emu, robot = emu_robot
    robot.connect()
    pid = robot._link.pid
    q0 = robot.joint_positions()
    thread = _when_moved(emu, q0, lambda: emu.side.inject("drop"))
    with pytest.raises(RobotDisconnected, match="127.0.0.1"):
        robot.execute(smooth_move(q0, q0 + np.radians([20, 0, 0, 0, 0, 0]), 3.0))
    thread.join()
    assert _gone(pid)  # killed and reaped when the link was lost, not left reconnecting
    emu.side.clear("drop")
    ports = (emu.settings.ports.rtde, emu.settings.ports.dashboard, emu.settings.ports.script)
    wait_for(lambda: all(listening(emu.host, p) for p in ports), timeout=10.0)
    robot.connect()
    stops = emu.side.state()["commands"].get("stop_script", 0)
    # ur-rtde's objects retry a lost connection for seconds (and then send stopScript): in
    # controller time, the new session's script keeps running through 3 s of that.
    # The test is the main loop here: it checks in while it waits, so the kicker keeps the new
    # script's RTDE watchdog fed.
    t = emu.side.state()["time"]
    wait_for(lambda: liveness.check_in() or emu.side.state()["time"] > t + 3.0, timeout=30.0)
    st = emu.side.state()
    assert st["program_running"] and st["commands"].get("stop_script", 0) == stops, st["commands"]
    assert robot.status().ok
