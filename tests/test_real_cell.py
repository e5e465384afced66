"""The real cell's app paths without hardware: the UR5e driver through the real ur-rtde
client (against nothing, a silent host, and the UR controller emulator backed by the twin),
camera recordings written by the SDK's own recorder, and replay."""

from __future__ import annotations

import contextlib
import io
import json
import socket
import threading
import time
from pathlib import Path

import pytest

from tso_app.cli import main


@pytest.fixture(scope="module")
def calibration_file(tmp_path_factory) -> Path:
    """A calibration the app accepts, made by `calibrate --fake` on the twin."""
    out = tmp_path_factory.mktemp("cal") / "calibration.json"
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert main(["calibrate", "--fake", "--poses", "6", "--out", str(out)]) == 0
    return out


class _CameraThatStarts:
    """A D415 stand-in for the tests of the arm's address: the session starts the camera before
    it connects the arm, and this machine has no camera."""

    def start(self):
        pass

    def capture(self, timeout_s: float = 2.0):
        raise AssertionError("the arm tests never get to a capture")

    def stop(self):
        pass


@pytest.fixture
def camera_present(monkeypatch):
    import hardware.factory

    make_camera = hardware.factory.make_camera
    monkeypatch.setattr(hardware.factory, "make_camera",
                        lambda driver, *a, **k: _CameraThatStarts() if driver == "realsense" else make_camera(driver, *a, **k))


def _real(host: str, calibration: Path, out: Path, *extra) -> list[str]:
    return ["run", "--robot", "ur5e", "--host", host, "--calibration", str(calibration), "--baseline", "heuristic",
            "--out", str(out), "--set", "robot.connect_timeout_s=1.0", *extra]


def test_nothing_at_the_address_is_exit_3_naming_it(calibration_file, camera_present, tmp_path, capsys):
    t0 = time.monotonic()
    rc = main(_real("127.0.0.2", calibration_file, tmp_path / "r", "--dry-run"))
    took = time.monotonic() - t0
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 3 and took < 10
    assert len(err) == 1 and "127.0.0.2" in err[0] and "Remote Control" in err[0]
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["status"] == "fault" and summary["trace"][0] == ["CONNECT", "fault"]  # the robot before the camera


class SilentHost:
    """Listens on the UR ports of an address, accepts, and never answers."""

    def __init__(self, host: str, ports=(29999, 30004, 30003, 30001, 30002)):
        self.socks, self.conns = [], []
        for p in ports:
            s = socket.socket()
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, p))
            s.listen(8)
            self.socks.append(s)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._accept, daemon=True)
        self.thread.start()

    def _accept(self):
        for s in self.socks:
            s.settimeout(0.05)
        while not self._stop.is_set():
            for s in self.socks:
                try:
                    self.conns.append(s.accept()[0])
                except OSError:
                    pass

    def close(self):
        self._stop.set()
        self.thread.join()
        for c in self.conns + self.socks:
            c.close()


def test_a_host_that_accepts_and_never_answers_ends_within_the_timeout(calibration_file, camera_present, tmp_path,
                                                                     capsys):
    silent = SilentHost("127.0.0.3")
    try:
        t0 = time.monotonic()
        rc = main(_real("127.0.0.3", calibration_file, tmp_path / "r", "--dry-run"))
        took = time.monotonic() - t0
    finally:
        silent.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 3 and took < 10, (rc, took)
    assert len(err) == 1 and "127.0.0.3" in err[0]


def test_the_real_arm_does_not_move_without_a_terminal_to_confirm_at(calibration_file, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    rc = main(_real("127.0.0.2", calibration_file, tmp_path / "r"))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "first motion" in err[0] and "--dry-run" in err[0]


def test_home_on_the_real_arm_needs_a_terminal(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    assert main(["home", "--robot", "ur5e", "--host", "127.0.0.2"]) == 2
    assert "confirmation" in capsys.readouterr().err
    assert main(["home", "--fake", "--yes"]) == 0
    assert "at the observation pose" in capsys.readouterr().out


# What the emulator's dashboard says it is (hardware.sim.ur_controller.settings.EmulatorSettings).
EMULATED_ARM = {"device": "robot", "model": "UR5", "serial": "20235500001", "firmware": "PolyScope 5.15.0.0"}


def _arm_and_twin_camera(devices: list[dict]) -> list[dict]:
    """The devices of a record, the twin camera's render settings left out (its own test)."""
    camera = {k: v for k, v in devices[-1].items() if k != "settings"}
    assert camera == {"device": "camera", "model": "D415 twin (MuJoCo render)", "serial": "twin:wrist_camera",
                      "firmware": devices[-1]["firmware"]} and devices[-1]["settings"]["source"] == "twin"
    return devices[:-1]


# ---- the whole state machine on the real UR5e driver, over ur-rtde, to the emulator -------------
@pytest.mark.ur_emulator
def test_run_fake_rtde_runs_the_state_machine_on_the_real_driver(tmp_path, capsys):
    out = tmp_path / "r"
    rc = main(["run", "--fake", "--rtde", "--baseline", "heuristic", "--seed", "2", "--out", str(out), "--json"])
    captured = capsys.readouterr()
    assert rc in (0, 4), captured.err
    run = json.loads((out / "run.json").read_text())
    assert "ur-rtde" in run["drivers"] and "camera twin" in run["drivers"]
    # Which arm made the record, as its controller (the emulator) reported it at connect.
    assert _arm_and_twin_camera(json.loads((out / "summary.json").read_text())["devices"]) == [EMULATED_ARM]
    steps = [json.loads(x) for x in (out / "steps.jsonl").read_text().splitlines()]
    moved = [s for s in steps if s.get("executed")]
    # The wrist force reading came through ur-rtde into the record, and every push stayed under the
    # push force limit. How hard a push meets the objects depends on when the packages arrive, so
    # the episode is not the same on every host (measured at seed 2: here one push at 4.8 N; on the
    # CI host two pushes, 1.66 N and 0.73 N); a reading that did not come through is 0 N throughout.
    forces = [s["execution"]["tcp_force_max_n"] for s in moved]
    assert moved and all(0.0 <= f < 50.0 for f in forces) and max(forces) > 0.3, forces
    assert all(s["execution"]["tcp_force_max_pushing_n"] <= s["execution"]["tcp_force_max_n"] for s in moved)
    assert all(s["execution"]["final_joint_error_deg"] < 0.1 for s in moved)
    # Before each push the driver asked the controller's safety limits of some of its waypoints.
    assert all(0 < s["execution"]["controller_limits_checked"]["waypoints"] < s["execution"]["controller_limits_checked"]["of"]
               for s in moved)
    assert (out / "episode_000" / "step_00_rgb.png").exists()  # the twin camera saw the emulator's world


@pytest.mark.ur_emulator
@pytest.mark.parametrize("pendant, refused_by", [
    (["sim.emulator_safety_plane_z_m=0.04"], "isPoseWithinSafetyLimits"),  # a plane 4 cm above the table top
    (["sim.emulator_joint_min_deg=[6.0, -360, -360, -360, -360, -360]",  # the shoulder pan within 6..8.5 deg
      "sim.emulator_joint_max_deg=[8.5, 360, 360, 360, 360, 360]"], "its joint limits (isJointsWithinSafetyLimits"),
])
def test_run_fake_rtde_outside_the_controllers_safety_limits_is_a_refused_plan_exit_4(pendant, refused_by, tmp_path,
                                                                                       capsys):
    """The emulator's pendant set so that the first push leaves its safety limits: the driver
    asks before moving, and the app refuses the plan (exit 4), nothing moved."""
    out = tmp_path / "r"
    rc = main(["run", "--fake", "--rtde", "--baseline", "heuristic", "--seed", "2", "--out", str(out),
               *[a for p in pendant for a in ("--set", p)]])
    err = capsys.readouterr().err
    assert rc == 4, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "attention" and summary["outcomes"]["refused"] == 1
    steps = [json.loads(x) for x in (out / "steps.jsonl").read_text().splitlines()]
    refused = steps[-1]["refused"]
    assert "outside the controller's safety limits" in refused and refused_by in refused
    assert steps[-1]["executed"] is False and not any(s.get("executed") for s in steps)


@pytest.mark.ur_emulator
def test_a_protective_stop_over_rtde_ends_in_exit_3(tmp_path, capsys):
    out = tmp_path / "r"
    rc = main(["run", "--fake", "--rtde", "--fault", "protective_stop", "--baseline", "heuristic", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 3 and len(err) == 1 and "protective stop" in err[0]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "fault" and ["FAULT", "ok"] in summary["trace"]
    assert _arm_and_twin_camera(summary["devices"]) == [EMULATED_ARM]


@pytest.mark.ur_emulator
def test_busy_emulator_ports_are_exit_2(tmp_path, capsys):
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind(("127.0.0.1", 30004))
    s.listen(1)
    try:
        rc = main(["run", "--fake", "--rtde", "--baseline", "heuristic", "--out", str(tmp_path / "r")])
    finally:
        s.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "30004" in err[0] and "in use" in err[0]


# ---- recordings and replay --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def twin_recording(tmp_path_factory):
    """`run --fake --record-camera` of two episodes: the twin camera's frames as a D415 recording."""
    d = tmp_path_factory.mktemp("rec")
    rec = d / "run.db3"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
        rc = main(["run", "--fake", "--baseline", "heuristic", "--episodes", "2", "--seed", "3",
                   "--record-camera", str(rec), "--out", str(d / "r"), "--json"])
    assert rc == 0
    steps = [json.loads(x) for x in (d / "r" / "steps.jsonl").read_text().splitlines()]
    episodes = [json.loads(x) for x in (d / "r" / "episodes.jsonl").read_text().splitlines()]
    captures = len(steps) + len(episodes)  # one look per action, and the look that ended each episode
    return rec, captures


def test_record_camera_never_overwrites(twin_recording, tmp_path, capsys):
    rec, _ = twin_recording
    assert main(["run", "--fake", "--record-camera", str(rec), "--out", str(tmp_path / "r")]) == 2
    assert "never overwritten" in capsys.readouterr().err


def test_replay_plays_every_frame_through_features_policy_and_planner(twin_recording, tmp_path, capsys):
    rec, captures = twin_recording
    out = tmp_path / "replay"
    rc = main(["replay", str(rec), "--baseline", "heuristic", "--out", str(out), "--json"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    res = json.loads(captured.out.strip().splitlines()[-1])
    from tso_app.config import load_config

    per_look = load_config(None).camera.depth_frames  # the run recorded every frame of each look
    assert res["frames"] == captures and res["frames_read"] == captures * per_look
    assert res["target_visible"] >= captures - 1 and res["planned"] + res["singulated"] + res["refused"] == \
        res["target_visible"]
    steps = [json.loads(x) for x in (out / "steps.jsonl").read_text().splitlines()]
    assert steps and all(s["plan"]["mode"] == "arm" and "executed" in s and not s["executed"] for s in steps)
    assert (out / "episode_000" / "step_00_heightmap.png").exists()
    rc = main(["replay", str(rec), "--every", "2", "--baseline", "heuristic", "--out", str(tmp_path / "r2"), "--json"])
    res2 = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and res2["frames"] == (captures + 1) // 2


def test_replay_of_a_missing_file_is_exit_2(tmp_path, capsys):
    assert main(["replay", str(tmp_path / "none.db3")]) == 2
    assert "no such recording" in capsys.readouterr().err


# ---- the hardware-in-the-loop checklist -------------------------------------------------------------
def test_check_on_the_twin_runs_every_step_and_writes_a_report(tmp_path, capsys):
    out = tmp_path / "check"
    rc = main(["check", "--fake", "--yes", "--push", "--baseline", "heuristic", "--out", str(out), "--json"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    res = json.loads(captured.out.strip().splitlines()[-1])
    assert res["passed"] == res["steps"] == 8
    report = json.loads((out / "report.json").read_text())
    assert [s["name"] for s in report["steps"]] == ["camera", "robot", "calibration", "limits", "home", "dry_run_push",
                                                  "air_push", "real_push"]
    for name in ("camera_rgb.png", "camera_depth.png", "calibration_overlay.png", "dry_run_push.png"):
        assert (out / name).stat().st_size > 0
    assert "look at" not in report["steps"][0] and report["steps"][0]["look"]
    assert "the table's depth noise 0.0 mm, 0.0% of its cells" in report["steps"][5]["detail"]
    assert ("joint ranges [-120, 160], [-360, 360], [-360, 360], [-360, 360], [-360, 360], [-270, 90] deg"
            in report["steps"][3]["detail"])
    import mujoco

    assert _arm_and_twin_camera(report["devices"]) == [{"device": "robot", "model": "UR5e twin", "serial": "",
                                                        "firmware": f"MuJoCo {mujoco.__version__}"}]


def test_check_refuses_a_camera_too_noisy_for_the_features_before_any_push(tmp_path, capsys, monkeypatch):
    import dataclasses

    import policies.heightmap

    fit = policies.heightmap.fit_table_plane
    monkeypatch.setattr(policies.heightmap, "fit_table_plane",  # every look: 20 % of the table specks
                        lambda *a, **k: dataclasses.replace(fit(*a, **k), speck_fraction=0.2))
    out = tmp_path / "check"
    rc = main(["check", "--fake", "--yes", "--push", "--baseline", "heuristic", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 4 and "step 6 (dry_run_push) failed: the depth image is too noisy: 20.0% of the table's cells" in err
    assert [s["name"] for s in json.loads((out / "report.json").read_text())["steps"]][-1] == "dry_run_push"


def test_check_stops_at_a_failed_step_with_exit_4(tmp_path, capsys):
    out = tmp_path / "check"
    # A camera whose depth is mostly missing fails step 1; nothing after it runs.
    rc = main(["check", "--fake", "--yes", "--baseline", "heuristic", "--out", str(out),
               "--set", "camera.depth_max=0.3"])
    err = capsys.readouterr().err
    assert rc == 4 and "step 1 (camera) failed" in err
    report = json.loads((out / "report.json").read_text())
    assert len(report["steps"]) == 1 and report["passed"] is False


def test_check_without_a_terminal_needs_yes(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    assert main(["check", "--fake", "--out", str(tmp_path / "c")]) == 2
    assert "--yes" in capsys.readouterr().err


@pytest.mark.ur_emulator
def test_check_through_the_ur_controller_emulator(tmp_path, capsys):
    out = tmp_path / "check"
    rc = main(["check", "--fake", "--rtde", "--yes", "--baseline", "heuristic", "--out", str(out), "--json"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    res = json.loads(captured.out.strip().splitlines()[-1])
    assert res["passed"] == res["steps"] == 7  # without --push
    report = json.loads((out / "report.json").read_text())
    assert "ur-rtde" in report["drivers"] and _arm_and_twin_camera(report["devices"]) == [EMULATED_ARM]
    assert "UR5, serial 20235500001, PolyScope 5.15.0.0; joints" in report["steps"][1]["detail"]
    # Step 4 probed the controller's own safety limits and printed what it accepts: every joint
    # end (the emulator's +-360 deg) and every corner of the workspace box (its plane is 5 cm
    # below the table top).
    limits = res["results"][3]
    assert limits["name"] == "limits"
    detail = limits["detail"]
    assert "isJointsWithinSafetyLimits" in detail and "isPoseWithinSafetyLimits" in detail
    assert detail.count("-360.0 deg accepted") + detail.count("360.0 deg accepted") >= 6
    corners = [line for line in detail.splitlines() if line.strip().startswith("(")]
    assert len(corners) == 8 and all(line.endswith("accepted") for line in corners), corners
    assert "REFUSED" not in detail and "-360.0 deg accepted" in captured.out
