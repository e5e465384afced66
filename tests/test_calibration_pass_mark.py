"""A calibration has a pass mark ([calibration] max_residual_*, max_table_correction_mm):
`calibrate` refuses one past it (its report marked "refused", no file written, an existing one
left as it is, exit 4), and the loader refuses a file whose recorded residuals are past it.

The faults of the issue, measured on the twin (tests/scripts/calibration_spread.py, 8 seeds):
the board's printed size entered 2 % wrong moves the residuals (0.06 -> 0.26 px, 0.04 -> 0.12
mm, 0.03 -> 0.08 deg) but stays under the defaults, which come from real-cell practice (0.5 px,
1 mm, 0.3 deg); 10 mm of depth noise moves no residual, only the depth plane's correction of
the board's table (0.03 -> up to 1 mm; from 12 mm the plane is not fitted at all). So the tests
set limits between the twin's own spread and each fault's, and check the nominal twin passes
the same limits."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import re
from pathlib import Path

import pytest

from tso_app.cli import main

BOARD_2PCT = ("--set", "calibration.board_square_m=0.0408", "--set", "calibration.board_marker_m=0.0306")
TIGHT_PX = ("--set", "calibration.max_residual_px=0.15")  # twin at most 0.062 px; the 2 % board 0.26 px
TIGHT_TABLE = ("--set", "calibration.max_table_correction_mm=0.4")  # twin at most 0.05 mm; 10 mm noise, seed 1: 0.93


def _run(argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def _calibrate(out: Path, *extra, poses: int = 12) -> tuple[int, dict, str]:
    rc, stdout, err = _run(["calibrate", "--fake", "--json", "--poses", str(poses), "--seed", "1", "--out", str(out),
                            *extra])
    return rc, json.loads(stdout.strip().splitlines()[-1]), err


def test_a_board_entered_2_percent_wrong_is_refused_and_the_old_file_kept(tmp_path):
    out = tmp_path / "calibration.json"
    out.write_text('{"an": "existing calibration"}\n')
    before = hashlib.sha256(out.read_bytes()).hexdigest()
    rc, summary, err = _calibrate(out, *BOARD_2PCT, *TIGHT_PX, poses=6)
    assert rc == 4, err
    assert summary["file"] is None and summary["refused"].startswith("RMS residual")
    assert summary["residual_px"] > 0.15 and "max_residual_px" in summary["refused"]
    assert "refused by the pass mark" in err and "left as it is" in err
    assert hashlib.sha256(out.read_bytes()).hexdigest() == before
    assert not [p for p in tmp_path.iterdir() if ".bak" in p.name]  # nothing moved aside either
    report = Path(summary["report"]) / "residuals.txt"
    assert report.read_text().startswith("REFUSED: RMS residual")


def test_the_nominal_twin_passes_the_same_pass_mark(tmp_path):
    rc, summary, err = _calibrate(tmp_path / "calibration.json", *TIGHT_PX, *TIGHT_TABLE)
    assert rc == 0, err
    assert summary["file"] and summary["residual_px"] < 0.15


def test_depth_noise_that_degrades_the_plane_fit_is_refused(tmp_path):
    rc, summary, err = _calibrate(tmp_path / "calibration.json", "--depth-noise", "0.010", *TIGHT_TABLE)
    assert rc == 4, err
    assert summary["table_correction_mm"] > 0.4 and "max_table_correction_mm" in summary["refused"]
    assert not (tmp_path / "calibration.json").exists()


@pytest.fixture(scope="module")
def good_file(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("cal") / "calibration.json"
    rc, _, err = _run(["calibrate", "--fake", "--poses", "4", "--out", str(out)])
    assert rc == 0, err
    return out


@pytest.mark.parametrize("key, field", [("max_residual_px", "residuals.px"), ("max_residual_mm", "residuals.mm"),
                                        ("max_residual_deg", "residuals.deg"),
                                        ("max_table_correction_mm", "table_plane.correction_mm")])
def test_the_loader_refuses_a_file_past_the_configs_pass_mark(good_file, tmp_path, key, field):
    rc, _, err = _run(["run", "--fake", "--mode", "arm", "--dry-run", "--episodes", "1", "--calibration", str(good_file),
                       "--out", str(tmp_path / "r"), "--set", f"calibration.{key}=0.0001"])
    assert rc == 2, err
    line = err.strip().splitlines()[-1]
    assert str(good_file) in line and field in line and key in line


def test_a_file_with_its_residuals_missing_is_refused(good_file, tmp_path):
    doc = json.loads(good_file.read_text())
    doc["residuals"].pop("mm")
    path = tmp_path / "no-residuals.json"
    path.write_text(json.dumps(doc))
    rc, _, err = _run(["run", "--fake", "--mode", "arm", "--dry-run", "--episodes", "1", "--calibration", str(path),
                       "--out", str(tmp_path / "r")])
    assert rc == 2 and "residuals.mm" in err, err


def _check(tmp_path, calibration: Path) -> tuple[int, dict]:
    out = tmp_path / "check"
    rc, _, err = _run(["check", "--fake", "--yes", "--calibration", str(calibration), "--out", str(out)])
    report = json.loads((out / "report.json").read_text())
    return rc, next(s for s in report["steps"] if s["name"] == "calibration")


def test_check_step_3_measures_the_calibration_on_the_board_in_pixels(good_file, tmp_path):
    import numpy as np

    rc, step = _check(tmp_path / "good", good_file)
    assert step["passed"], step
    rms, worst = (float(v) for v in re.search(r"([0-9.]+) px RMS, ([0-9.]+) px at most", step["detail"]).groups())
    assert worst < 1.0 and rms <= worst
    # The wrist camera 5 mm off where the file puts it: the corners land far from the prediction.
    doc = json.loads(good_file.read_text())
    T = np.array(doc["T_flange_camera"])
    T[0, 3] += 0.005
    doc["T_flange_camera"] = T.tolist()
    moved = tmp_path / "moved.json"
    moved.write_text(json.dumps(doc))
    rc, step = _check(tmp_path / "moved", moved)
    assert rc == 4 and not step["passed"], step
    assert "calibrate again" in step["detail"] and "check_max_corner_px" in step["detail"]
