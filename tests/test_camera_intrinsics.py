"""The D415's own intrinsics ([camera] intrinsics = "device"): a recording at other intrinsics
replays on an unedited config, and a calibration file is checked against the camera that
streams (its serial, its resolution, its intrinsics), exit 2 naming both."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest

from tso_app.cli import main


def _run(argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def _record(folder: Path, *sets: str) -> Path:
    """The twin's wrist D415 written by the SDK's recorder during a one-step dry run."""
    rec = folder / "rec.db3"
    argv = ["run", "--fake", "--dry-run", "--episodes", "1", "--set", "episode.max_steps=1", "--record-camera",
            str(rec), "--out", str(folder / "run")]
    for s in sets:
        argv += ["--set", s]
    rc, _, err = _run(argv)
    assert rc == 0, err
    return rec


@pytest.fixture(scope="module")
def recording_910(tmp_path_factory) -> Path:
    """Colour 1280x720 at fx = fy = 910 (the config says 894)."""
    return _record(tmp_path_factory.mktemp("rec910"), "camera.fx=910", "camera.fy=910")


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    return _record(tmp_path_factory.mktemp("rec"))


@pytest.fixture(scope="module")
def calibration(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("cal") / "calibration.json"
    rc, _, err = _run(["calibrate", "--fake", "--poses", "4", "--out", str(out)])
    assert rc == 0, err
    return out


def test_a_recording_at_other_intrinsics_replays_on_an_unedited_config(recording_910, tmp_path):
    rc, out, err = _run(["replay", str(recording_910), "--baseline", "heuristic", "--out", str(tmp_path / "r"),
                         "--json"])
    summary = json.loads(out.strip().splitlines()[-1])
    assert rc == 0, err
    assert summary["target_visible"] == summary["frames"] >= 1 and summary["planned"] >= 1, summary
    # The check against the config's numbers is still there for whoever asks for it.
    rc, out, err = _run(["replay", str(recording_910), "--baseline", "heuristic", "--out", str(tmp_path / "c"),
                         "--set", "camera.intrinsics=config"])
    assert rc == 3 and "fx=910.0" in err and "disagree with the config's" in err


def _edited(calibration: Path, tmp_path: Path, **camera) -> Path:
    doc = json.loads(calibration.read_text())
    doc["camera"].update(camera)
    path = tmp_path / "edited.json"
    path.write_text(json.dumps(doc))
    return path


def test_a_calibration_from_another_camera_is_refused_naming_both_serials(calibration, recording, tmp_path):
    other = _edited(calibration, tmp_path, serial="821312062833")
    rc, _, err = _run(["replay", str(recording), "--baseline", "heuristic", "--calibration", str(other),
                       "--out", str(tmp_path / "r")])
    assert rc == 2, err
    line = next(t for t in err.splitlines() if "camera.serial" in t)
    assert "821312062833" in line and "twin-d415" in line and str(other) in line


def test_a_calibration_at_another_resolution_is_refused_naming_both(calibration, recording, tmp_path):
    other = _edited(calibration, tmp_path, width=848, height=480)
    rc, _, err = _run(["replay", str(recording), "--baseline", "heuristic", "--calibration", str(other),
                       "--out", str(tmp_path / "r")])
    assert rc == 2, err
    assert "made at 848x480, the camera streams 1280x720" in err and "camera.width" in err


def test_the_calibration_of_the_camera_that_streams_is_accepted(calibration, recording, tmp_path):
    """The twin's calibration ("twin:wrist_camera") and its recording ("twin-d415"): one camera."""
    rc, out, err = _run(["replay", str(recording), "--baseline", "heuristic", "--calibration", str(calibration),
                         "--out", str(tmp_path / "r"), "--json"])
    assert rc == 0, err
    assert json.loads(out.strip().splitlines()[-1])["planned"] >= 1


# --------------------------------------------------------------------------- identity and settings

def test_a_recording_reports_the_settings_it_was_made_with(tmp_path):
    import numpy as np

    from hardware.realsense.driver import RealSenseCamera
    from hardware.realsense.settings import RealSenseSettings
    from hardware.realsense.synthetic import SyntheticCamera, write_recording
    from hardware.types import Intrinsics

    k = Intrinsics(96, 72, 80.0, 80.0, 47.5, 35.5)
    options = {"depth": {"visual_preset": 1, "laser_power": 150}, "color": {"enable_auto_exposure": 0, "exposure": 166,
                                                                         "gain": 64, "white_balance": 4600}}
    device = SyntheticCamera(color=k, depth=k, depth_scale=0.001, fps=30, serial="821312062833", options=options,
                             firmware="5.15.0.2", recommended_firmware="5.16.0.1")
    path = tmp_path / "opt.db3"
    write_recording(path, [(np.zeros((72, 96, 3), np.uint8), np.full((72, 96), 0.5, np.float32))] * 2, device)
    settings = RealSenseSettings(serial="", width=96, height=72, fps=30, depth_width=96, depth_height=72, depth_min=0.1,
                                 depth_max=2.0, timeout_s=1.0, warmup_frames=0, filters=(), fx=1.0, fy=1.0, cx=0.0,
                                 cy=0.0, intrinsics_tolerance=1.0, intrinsics_source="device",
                                 playback_file=str(path), record_file="")
    camera = RealSenseCamera(settings)
    camera.start()
    try:
        who = camera.identity
    finally:
        camera.stop()
    assert (who.device, who.model, who.serial, who.firmware) == ("camera", "Intel RealSense D415", "821312062833",
                                                                 "firmware 5.15.0.2")
    s = who.settings
    assert (s["visual_preset"], s["laser_power"], s["color_auto_exposure"], s["color_exposure"], s["color_gain"],
            s["color_white_balance"]) == (1.0, 150.0, 0.0, 166.0, 64.0, 4600.0)
    assert s["depth_units_m"] == pytest.approx(0.001) and s["color_auto_white_balance"] is None
    assert s["source"].startswith("recording") and "5.16.0.1" in s["warning"]


def test_run_and_replay_records_list_the_camera_and_its_settings(recording, tmp_path):
    rc, _, err = _run(["run", "--fake", "--mode", "arm", "--dry-run", "--episodes", "1", "--set", "episode.max_steps=1",
                       "--out", str(tmp_path / "run")])
    assert rc == 0, err
    devices = json.loads((tmp_path / "run" / "summary.json").read_text())["devices"]
    camera = next(d for d in devices if d["device"] == "camera")
    assert camera["serial"] == "twin:wrist_camera" and camera["settings"]["width"] == 1280
    assert camera["settings"]["source"] == "twin" and "depth_noise_m" in camera["settings"]
    rc, _, err = _run(["replay", str(recording), "--baseline", "heuristic", "--out", str(tmp_path / "replay")])
    assert rc == 0, err
    devices = json.loads((tmp_path / "replay" / "summary.json").read_text())["devices"]
    camera = next(d for d in devices if d["device"] == "camera")
    assert camera["serial"] == "twin-d415" and camera["firmware"].startswith("firmware ")
    assert camera["settings"]["depth_units_m"] == pytest.approx(0.0001) and "recording" in camera["settings"]["source"]
