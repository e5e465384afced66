"""The contract for ``replay`` (issue 31): a recording that cannot be played, or that gives no
frame, is exit 2 with one line, never "done"; and the record's summary says what the process
did (its status and exit_code agree with the exit code)."""

from __future__ import annotations

import contextlib
import io
import json
import random

import numpy as np
import pytest

from hardware.realsense.synthetic import SyntheticCamera, recorded_frames, write_recording
from tso_app.cli import main
from tso_app.config import load_config

PER_LOOK = load_config(None).camera.depth_frames  # frames per look, as replay plays them


@pytest.fixture(scope="module")
def good_recording(tmp_path_factory):
    """`run --fake --record-camera` of one episode: a D415 recording of the twin camera."""
    d = tmp_path_factory.mktemp("rec")
    rec = d / "good.db3"
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        rc = main(["run", "--fake", "--baseline", "heuristic", "--episodes", "1", "--seed", "3",
                   "--record-camera", str(rec), "--out", str(d / "r")])
    assert rc == 0
    return rec


def _replay(rec, out, capsys) -> tuple[int, str, dict]:
    rc = main(["replay", str(rec), "--baseline", "heuristic", "--out", str(out)])
    err = capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    return rc, err, summary


def _damaged(good, path, how: str):
    data = good.read_bytes()
    if how == "zero":
        path.write_bytes(b"")
    elif how == "text":
        path.write_text("hello, this is not a recording\n")
    elif how == "truncated":
        path.write_bytes(data[: len(data) // 3])
    else:  # 400 random bytes written over the frames' data (offset in bytes)
        rng = random.Random(0)
        b = bytearray(data)
        b[how:how + 400] = bytes(rng.getrandbits(8) for _ in range(400))
        path.write_bytes(bytes(b))
    return path


@pytest.mark.parametrize("how", ["zero", "text", "truncated"])
def test_an_unplayable_recording_is_exit_2_and_the_record_says_so(good_recording, tmp_path, capsys, how):
    rec = _damaged(good_recording, tmp_path / f"{how}.db3", how)
    rc, err, summary = _replay(rec, tmp_path / "out", capsys)
    assert rc == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert f"{how}.db3: not a recording pyrealsense2 can read" in err
    assert (summary["status"], summary["exit_code"]) == ("bad input", 2)
    assert "not a recording pyrealsense2 can read" in summary["fault"]


@pytest.mark.parametrize("offset", [20000, 200000])
def test_a_recording_whose_frames_cannot_be_read_is_exit_2_never_done(good_recording, tmp_path, capsys, offset):
    rec = _damaged(good_recording, tmp_path / "bytes.db3", offset)
    rc, err, summary = _replay(rec, tmp_path / "out", capsys)
    assert rc == 2 and "Traceback" not in err
    assert err.strip().startswith(f"{rec}: the recording gave no whole look (")
    assert (summary["status"], summary["exit_code"], summary["episodes"]) == ("bad input", 2, 0)


def test_a_good_recording_replays_and_its_summary_agrees_with_exit_0(good_recording, tmp_path, capsys):
    rc, err, summary = _replay(good_recording, tmp_path / "out", capsys)
    assert rc == 0, err
    assert summary["exit_code"] == 0 and summary["status"] == "stopped" and summary["episodes"] >= 2


def _config_recording(path, streams, frames: int):
    """A recording by the SDK's software device of the packaged config's D415 (its colour
    intrinsics and fps, so only the streams can make it unplayable), with ``streams`` only:
    ``frames`` frames of a flat table 0.6 m away."""
    from tso_app import cell

    cfg = load_config(None)
    k = cell.realsense_settings(cfg).expected_intrinsics
    camera = SyntheticCamera(color=k, depth=k, depth_scale=0.0001, fps=cfg.camera.fps)
    frame = (np.full((k.height, k.width, 3), 128, np.uint8), np.full((k.height, k.width), 0.6, np.float32))
    assert write_recording(path, [frame] * frames, camera, streams=streams) == frames
    return path


@pytest.mark.parametrize("streams, frames, says", [
    (("depth",), PER_LOOK, ": has no colour 1280x720 at 30 fps with depth; it holds depth 1280x720 z16 30 fps "),
    (("color",), PER_LOOK, ": has no colour 1280x720 at 30 fps with depth; it holds color 1280x720 rgb8 30 fps "),
    (("color", "depth"), 0, ": holds no stream: no frame was ever recorded in it"),
], ids=["depth-only", "colour-only", "frameless"])
def test_a_recording_without_colour_and_depth_frames_is_exit_2_never_done(tmp_path, capsys, streams, frames, says):
    rec = _config_recording(tmp_path / "partial.db3", streams, frames)
    assert recorded_frames(rec) == tuple(frames if s in streams else 0 for s in ("color", "depth"))
    rc, err, summary = _replay(rec, tmp_path / "out", capsys)
    assert rc == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert err.strip() == f"tso-app replay: {rec}{says}" + ("(check [camera] width/height/fps)" if frames else "")
    assert (summary["status"], summary["exit_code"], summary["episodes"]) == ("bad input", 2, 0)
    assert summary["fault"] == err.strip().removeprefix("tso-app replay: ")


def test_the_same_recording_with_both_streams_plays_a_look_without_a_target(tmp_path, capsys):
    """The control for the test above: written the same way with colour and depth, it plays;
    its one look (a bare table) sees no target, which is a look all the same, not bad input."""
    rec = _config_recording(tmp_path / "both.db3", ("color", "depth"), PER_LOOK)  # one look
    rc, err, summary = _replay(rec, tmp_path / "out", capsys)
    assert rc == 0, err
    assert (summary["status"], summary["exit_code"]) == ("stopped", 0)
    assert summary["fault"] == f"the recording ended after {PER_LOOK} frames"
    assert (summary["episodes"], summary["outcomes"]["lost"], summary["outcomes"]["stopped"]) == (2, 1, 1)


def test_a_recording_shorter_than_one_look_is_exit_2(tmp_path, capsys):
    rec = _config_recording(tmp_path / "short.db3", ("color", "depth"), PER_LOOK - 1)
    rc, err, summary = _replay(rec, tmp_path / "out", capsys)
    assert rc == 2 and "Traceback" not in err
    assert err.strip().startswith(f"{rec}: the recording gave no whole look ({PER_LOOK} frame(s), [camera] "
                                  f"depth_frames): it ended after {PER_LOOK - 1} frame(s); run record: ")
    assert (summary["status"], summary["exit_code"], summary["episodes"]) == ("bad input", 2, 0)
