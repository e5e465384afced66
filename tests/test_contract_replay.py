"""The contract for ``replay`` (issue 31): a recording that cannot be played, or that gives no
frame, is exit 2 with one line, never "done"; and the record's summary says what the process
did (its status and exit_code agree with the exit code)."""

from __future__ import annotations

import contextlib
import io
import json
import random

import pytest

from tso_app.cli import main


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
