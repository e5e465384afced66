"""Camera-to-table calibration: the board, the pieces of the solve, the file format and its
checks, and end to end on the twin against its (perturbed) truth."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
import math

import cv2
import numpy as np
import pytest

from calibration.board import BoardSpec, board_on_table, png_pixels_per_metre, write_printable_board
from calibration.detection import BoardObservation
from calibration.file import CalibrationError, LoadedCalibration, load_calibration, write_calibration
from calibration.handeye import HandEyeError, solve_hand_eye
from calibration.plane import fit_plane_ransac, table_on_plane
from calibration.transforms import homogeneous, invert, pose_difference, rpy_matrix
from hardware.types import Intrinsics
from tso_app import cli

# Perturbations of the twin's true mount and table, well beyond the bounds to recover them in.
OFFSETS = [
    "--set", "sim.mount_offset_xyz_m=[0.012, -0.008, 0.01]",
    "--set", "sim.mount_offset_rpy_deg=[2.0, -1.5, 3.0]",
    "--set", "sim.table_offset_xyz_m=[0.02, -0.015, 0.004]",
    "--set", "sim.table_yaw_deg=2.5",
]
BOUND_MM, BOUND_DEG = 2.0, 0.3
K = np.array([[894.0, 0, 639.5], [0, 894.0, 359.5], [0, 0, 1]])
INTRINSICS = Intrinsics(1280, 720, 894.0, 894.0, 639.5, 359.5)


def _perturbed_cfg(cfg):
    from tso_app.config import apply_overrides, parse_override

    for text in OFFSETS[1::2]:
        cfg = apply_overrides(cfg, *parse_override(text))
    return cfg


def _err(T, T_true) -> tuple[float, float]:
    dp, dr = pose_difference(T, T_true)
    return dp * 1000, math.degrees(dr)


# --------------------------------------------------------------------------- the board


def test_board_png_is_at_true_scale_and_never_overwritten(tmp_path, cfg, capsys):
    path = tmp_path / "board.png"
    assert cli.main(["calibrate", "--print-board", str(path), "--dpi", "200", "--json"]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    ppm = png_pixels_per_metre(path)
    assert ppm is not None and ppm[0] == ppm[1] == info["px_per_m"]
    assert abs(ppm[0] * 0.0254 - 200) < 1.0  # the nearest resolution with whole-pixel squares
    # Measure the printed squares: adjacent ChArUco corners are one square apart.
    from tso_app.cell import board_spec

    spec = board_spec(cfg)
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    corners, ids, _, _ = cv2.aruco.CharucoDetector(spec.board()).detectBoard(img)
    assert ids is not None and len(ids) == (spec.squares_x - 1) * (spec.squares_y - 1)
    pts = corners.reshape(-1, 2)[np.argsort(ids.ravel())]
    step_px = np.linalg.norm(np.diff(pts[: spec.squares_x - 1], axis=0), axis=1)
    assert np.allclose(step_px / ppm[0], spec.square_length, rtol=2e-3)
    assert info["width_mm"] == pytest.approx(img.shape[1] / ppm[0] * 1000, abs=0.1)
    before = path.read_bytes()
    assert cli.main(["calibrate", "--print-board", str(path)]) == 2
    assert "never overwritten" in capsys.readouterr().err
    assert path.read_bytes() == before
    with pytest.raises(FileExistsError):
        write_printable_board(spec, path)


def test_board_on_table_puts_the_centre_where_asked():
    T = board_on_table(7, 5, 0.04, (0.03, -0.02), math.radians(90), 0.003)
    spec = BoardSpec(7, 5, 0.04, 0.03, "DICT_4X4_50", T)
    centre = T @ spec.T_board_center
    assert np.allclose(centre[:3, 3], [0.03, -0.02, 0.003])
    assert np.allclose(T[:3, 2], [0, 0, -1])  # face up: the board's z points into the table
    assert np.allclose(T[:3, 0], [0, 1, 0], atol=1e-12)  # its x turned by the yaw
    with pytest.raises(ValueError, match="unknown ArUco dictionary"):
        BoardSpec(7, 5, 0.04, 0.03, "DICT_NOPE", T)


# --------------------------------------------------------------------------- the solve, synthetic


def _synthetic(mount: str, n: int, rng, spec: BoardSpec, X: np.ndarray, S: np.ndarray):
    """Flange poses and exact board observations for a known mount X and static S."""
    from calibration.poses import calibration_views

    flanges, obs = [], []
    pts = spec.corners()
    for v in calibration_views(n, 0.6, seed=1):
        if mount == "wrist":  # v: camera in the board's view frame, here the board frame itself
            T_base_camera = S @ homogeneous(np.diag([1.0, -1.0, -1.0]), (0.14, 0.1, 0)) @ v
            A = T_base_camera @ invert(X)
            B = invert(T_base_camera) @ S
        else:
            T_base_board = X @ invert(v) @ homogeneous(np.diag([1.0, -1.0, -1.0]), (-0.14, 0.1, 0))
            A = T_base_board @ invert(S)
            B = invert(X) @ T_base_board
        rvec, _ = cv2.Rodrigues(B[:3, :3])
        img, _ = cv2.projectPoints(pts, rvec, B[:3, 3], K, np.zeros(5))
        img = img.reshape(-1, 2) + rng.normal(0, 0.05, (len(pts), 2))
        flanges.append(A)
        obs.append(BoardObservation(np.arange(len(pts)), img, pts, B, 0.05, 17))
    return flanges, obs


@pytest.mark.parametrize("mount", ["wrist", "fixed"])
def test_hand_eye_rejects_a_bad_pose_and_recovers_the_mount(mount):
    rng = np.random.default_rng(0)
    spec = BoardSpec(7, 5, 0.04, 0.03, "DICT_4X4_50")
    X = homogeneous(rpy_matrix(0.03, -0.02, 0.05), (0.01, -0.08, 0.04)) if mount == "wrist" else \
        homogeneous(rpy_matrix(math.pi, 0.02, 0.01), (0.5, 0.01, 0.75))
    S = homogeneous(rpy_matrix(math.pi, 0, 0.1), (0.4, -0.1, 0.0)) if mount == "wrist" else \
        homogeneous(rpy_matrix(0.0, 0.0, 0.2), (0.0, 0.2, 0.01))
    flanges, obs = _synthetic(mount, 10, rng, spec, X, S)
    flanges[4] = flanges[4] @ homogeneous(rpy_matrix(0.0, 0.03, 0.0), (0.01, 0, 0))  # a robot pose 1 cm / 1.7 deg off
    sol = solve_hand_eye(mount, flanges, obs, K, T_board_center=spec.T_board_center)
    assert not sol.used[4] and sol.used.sum() == 9
    assert sol.rejected and sol.rejected[0][0] == 4
    mm, deg = _err(sol.X, X)
    assert mm < 0.5 and deg < 0.05
    assert sol.rms(sol.residual_px) < 0.2


def test_hand_eye_refuses_rotations_about_one_axis():
    spec = BoardSpec(7, 5, 0.04, 0.03, "DICT_4X4_50")
    X = homogeneous(np.eye(3), (0, -0.07, 0.03))
    S = homogeneous(rpy_matrix(math.pi, 0, 0), (0.5, 0.1, 0.0))
    flanges, obs = [], []
    for k in range(5):  # the flange only turns about its own z (the wrist 3 joint)
        A = homogeneous(rpy_matrix(math.pi, 0, 0.2 * k), (0.5, 0.0, 0.6))
        B = invert(X) @ invert(A) @ S
        obs.append(BoardObservation(np.arange(24), np.zeros((24, 2)), spec.corners(), B, 0.0, 17))
        flanges.append(A)
    with pytest.raises(HandEyeError, match="one axis only"):
        solve_hand_eye("wrist", flanges, obs, K)


def test_plane_fit_ignores_clutter_and_corrects_the_tilt():
    rng = np.random.default_rng(0)
    n_true = rpy_matrix(0.01, -0.02, 0.0)[:, 2]
    xy = rng.uniform(-0.25, 0.25, (4000, 2))
    basis = np.linalg.svd(n_true[None])[2][1:]
    P = 0.02 * n_true + xy @ basis + rng.normal(0, 0.002, (4000, 1)) * n_true
    clutter = rng.uniform([-0.2, -0.2, 0.01], [0.2, 0.2, 0.05], (1500, 3))  # objects on the table
    plane = fit_plane_ransac(np.vstack([P, clutter]), 0.004, up=np.array([0, 0, 1.0]))
    assert math.degrees(math.acos(plane.normal @ n_true)) < 0.05
    assert abs(plane.d - 0.02) < 3e-4
    T = table_on_plane(homogeneous(np.eye(3), (0.5, 0.0, 0.03)), plane)
    assert np.allclose(T[:3, 2], plane.normal) and abs(plane.normal @ T[:3, 3] - plane.d) < 1e-12


# --------------------------------------------------------------------------- the twin


def test_twin_offsets_move_the_true_camera_and_table(cfg):
    from hardware.ur5e.model import T_flange_camera
    from tso_app.cell import arm_spec, true_arm_spec, true_T_base_table, twin_calibration, twin_offsets

    p = _perturbed_cfg(cfg)
    o = twin_offsets(p)
    assert np.allclose(T_flange_camera(true_arm_spec(p)), T_flange_camera(arm_spec(p)) @ o.T_mount)
    assert np.allclose(true_T_base_table(p), p.table.T_base_table @ o.T_table)
    assert np.allclose(twin_offsets(cfg).T_mount, np.eye(4)) and np.allclose(twin_calibration(cfg).T_base_table,
                                                                              cfg.table.T_base_table)
    # The twin renders from the true mount: the rendered camera pose is flange @ true X.
    from hardware.factory import make_camera, make_robot
    from tso_app.cell import make_twin, twin_camera_settings, twin_robot_settings

    twin = make_twin(p, "arm")
    twin.new_scene("env1", 0)
    cam = make_camera("twin", twin_camera_settings(p, size=(160, 90)), twin=twin)
    robot = make_robot("twin", twin_robot_settings(p), twin=twin)
    robot.connect()
    frame = cam.capture()
    cam.stop()
    assert _err(frame.T_base_camera, robot.flange_pose() @ T_flange_camera(true_arm_spec(p)))[0] < 1e-6
    assert np.allclose(twin.world.T_base_table, true_T_base_table(p))


def test_calibration_board_is_visual_only(cfg):
    import dataclasses

    import mujoco

    from hardware.sim.calibration_board import BoardTexture
    from hardware.sim.world import TwinWorld
    from tso_app.cell import make_twin

    twin = make_twin(cfg, "fingertip")
    scene = twin.new_scene("env1", 3)
    plain = TwinWorld(scene, twin.settings.cell, twin.world_options())
    board = BoardTexture(np.full((40, 60, 3), 200, np.uint8), (0.3, 0.2), np.eye(4), 0.003)
    with_board = TwinWorld(scene, twin.settings.cell, dataclasses.replace(twin.world_options(), calibration_board=board))
    g = with_board.model.geom("calibration_board")
    assert g.contype == 0 and g.conaffinity == 0 and g.group == 1  # not in the ray-cast groups 0 and 2
    for w in (plain, with_board):
        w.step(200)
    assert plain.model.nbody == with_board.model.nbody
    for name in plain.object_names:
        assert np.array_equal(plain.object_pose(name), with_board.object_pose(name))
    m = with_board.model
    tid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TEXTURE, "calibration_board")
    assert (int(m.tex_width[tid]), int(m.tex_height[tid])) == (60, 40)
    adr = int(m.tex_adr[tid])
    assert np.all(m.tex_data[adr:adr + 60 * 40 * 3] == 200)  # the board's texels, not MuJoCo's flat white
    assert "calibration_board" not in plain.xml and mujoco.mj_name2id(plain.model, mujoco.mjtObj.mjOBJ_GEOM,
                                                                     "calibration_board") == -1


@pytest.fixture(scope="module")
def wrist_run(tmp_path_factory):
    """One eye-in-hand calibration of the perturbed twin through the CLI (8 poses)."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp("cal") / "calibration.json"
    buf, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
        code = cli.main(["calibrate", "--fake", "--poses", "8", "--out", str(out), "--json", *OFFSETS])
    return code, out, buf.getvalue(), err.getvalue()


def test_fake_eye_in_hand_end_to_end_recovers_the_truth(wrist_run, cfg):
    from hardware.ur5e.model import T_flange_camera
    from tso_app.cell import arm_spec, true_arm_spec, true_T_base_table

    code, out, stdout, stderr = wrist_run
    assert code == 0, stderr
    summary = json.loads(stdout.strip().splitlines()[-1])
    assert set(summary) >= {"file", "T_flange_camera", "T_base_table", "poses_used", "residual_px", "residual_mm",
                            "residual_deg"}
    assert summary["file"] == str(out) and summary["poses_used"] >= 6
    p = _perturbed_cfg(cfg)
    X_true, table_true = T_flange_camera(true_arm_spec(p)), true_T_base_table(p)
    # The nominal values the calibration starts from are far outside the bounds ...
    assert _err(T_flange_camera(arm_spec(p)), X_true)[0] > 5 * BOUND_MM
    assert _err(p.table.T_base_table, table_true)[1] > 5 * BOUND_DEG
    # ... and the result is inside them.
    for T, T_true in ((np.array(summary["T_flange_camera"]), X_true), (np.array(summary["T_base_table"]), table_true)):
        mm, deg = _err(T, T_true)
        assert mm < BOUND_MM and deg < BOUND_DEG, (mm, deg)
    assert summary["residual_px"] < 0.5
    # The file holds what the JSON says, and the app accepts it.
    cal = load_calibration(out, nominal_T_base_table=p.table.T_base_table, camera_intrinsics=p.camera.config_intrinsics,
                           mount="wrist")
    assert isinstance(cal, LoadedCalibration) and len(cal.sha256) == 64 and cal.path == out.resolve()
    assert np.allclose(cal.T_flange_camera, summary["T_flange_camera"])
    doc = json.loads(out.read_text())
    assert doc["format_version"] == 1 and doc["mount"] == "wrist" and doc["created"]
    assert len(doc["poses"]) == 8 and all({"residual_px", "residual_mm", "residual_deg"} <= set(q) for q in doc["poses"])
    assert doc["twin"]["depth_noise_m"] > 0  # --fake calibrates with depth noise on
    report = out.parent / "calibration_report"
    assert (report / "overlay.png").is_file()
    text = (report / "residuals.txt").read_text()
    assert "RMS over" in text and text.count("observation") == 1


def _tracking(record: Path) -> list[dict]:
    steps = [json.loads(x) for x in (record / "steps.jsonl").read_text().splitlines()]
    return [s["execution"]["fingertip_tracking"] for s in steps if s.get("execution", {}).get("fingertip_tracking")]


def test_a_run_with_the_calibration_pushes_where_it_planned(wrist_run, cfg, tmp_path, capsys):
    """run --fake --calibration FILE on the perturbed twin: the fingertip follows the planned
    line (mean <= 3 mm, max <= 5 mm). Planning with the nominal table instead misses it."""
    code, cal, _, stderr = wrist_run
    assert code == 0, stderr
    base = ["run", "--fake", "--baseline", "heuristic", "--seed", "2", "--episodes", "1", *OFFSETS]
    assert cli.main(base + ["--calibration", str(cal), "--out", str(tmp_path / "with")]) == 0, capsys.readouterr().err
    track = _tracking(tmp_path / "with")
    assert track, "no push executed"
    assert max(t["mean_m"] for t in track) <= 0.003 and max(t["max_m"] for t in track) <= 0.005, track
    record = json.loads((tmp_path / "with" / "calibration.json").read_text())
    assert record["file"] == str(cal.resolve()) and record["sha256"] == hashlib.sha256(cal.read_bytes()).hexdigest()
    # The same file with the nominal table and mount (what the app would assume uncalibrated).
    doc = json.loads(cal.read_text())
    doc["T_base_table"] = cfg.table.T_base_table.tolist()
    from hardware.ur5e.model import T_flange_camera
    from tso_app.cell import arm_spec

    doc["T_flange_camera"] = T_flange_camera(arm_spec(cfg)).tolist()
    nominal = tmp_path / "nominal.json"
    nominal.write_text(json.dumps(doc))
    rc = cli.main(base + ["--calibration", str(nominal), "--out", str(tmp_path / "without")])
    capsys.readouterr()
    track = _tracking(tmp_path / "without")
    assert rc in (0, 3, 4) and track
    assert max(t["mean_m"] for t in track) > 0.005  # the 2 cm table offset shows


def test_the_real_cell_refuses_to_run_without_a_calibration_file(tmp_path, capsys):
    from hardware.errors import DriverUnavailable

    try:
        rc = cli.main(["run", "--robot", "ur5e", "--dry-run", "--out", str(tmp_path / "r")])
    except DriverUnavailable:  # pragma: no cover - the CLI turns it into exit 2
        rc = 2
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "[calibration] file" in err[0] and "tso-app calibrate" in err[0]


def test_a_second_write_keeps_the_first_file_as_a_backup(tmp_path):
    path = tmp_path / "cal.json"
    assert write_calibration(path, {"n": 1}) is None
    backup = write_calibration(path, {"n": 2})
    assert backup is not None and backup.parent == tmp_path and backup.name.startswith("cal.")
    assert json.loads(backup.read_text()) == {"n": 1} and json.loads(path.read_text()) == {"n": 2}
    third = write_calibration(path, {"n": 3})
    assert third != backup and json.loads(third.read_text()) == {"n": 2}
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")) == []


def test_fixed_camera_with_a_held_board_recovers_the_truth(tmp_path, cfg, capsys):
    out = tmp_path / "fixed.json"
    code = cli.main(["calibrate", "--fake", "--mount", "fixed", "--poses", "8", "--out", str(out), "--json",
                     "--set", 'camera.mount="fixed"', *OFFSETS])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    summary = json.loads(captured.out.strip().splitlines()[-1])
    p = _perturbed_cfg(cfg)
    from tso_app.cell.calibration_procedure import nominal_fixed_camera
    from tso_app.cell import true_T_base_table, twin_offsets

    # The truth, from the config: the fixed camera rides on the true table, moved by the mount offset.
    T_cam_true = true_T_base_table(p) @ invert(p.table.T_base_table) @ nominal_fixed_camera(p) @ twin_offsets(p).T_mount
    assert _err(nominal_fixed_camera(p), T_cam_true)[0] > 5 * BOUND_MM
    for T, T_true in ((np.array(summary["T_base_camera"]), T_cam_true),
                      (np.array(summary["T_base_table"]), true_T_base_table(p))):
        mm, deg = _err(T, T_true)
        assert mm < BOUND_MM and deg < BOUND_DEG, (mm, deg)
    assert "T_flange_camera" not in summary


def test_manual_poses_on_the_twin(tmp_path, capsys):
    out = tmp_path / "manual.json"
    code = cli.main(["calibrate", "--fake", "--manual", "--poses", "5", "--out", str(out), "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    summary = json.loads(captured.out.strip().splitlines()[-1])
    assert summary["poses_used"] == 5
    assert json.loads(out.read_text())["poses"][1]["label"] == "manual 1"
    assert summary["twin_truth_error"]["mount"]["mm"] < BOUND_MM


def test_poses_the_gate_refuses_are_skipped(tmp_path, capsys, cfg):
    out = tmp_path / "small_box.json"
    box = ["--set", "safety.workspace_min=[-0.15, -0.15, -0.001]", "--set", "safety.workspace_max=[0.15, 0.15, 0.8]"]
    assert cli.main(["calibrate", "--fake", "--poses", "6", "--out", str(out), "--json", *box]) == 0
    captured = capsys.readouterr()
    assert "refused (gate): workspace" in captured.err
    doc = json.loads(out.read_text())
    assert doc["residuals"]["poses_used"] == 6
    T_table_base = invert(cfg.table.T_base_table)  # the box is drawn around the nominal table
    for p in doc["poses"]:  # every pose the robot went to is inside the box
        flange = T_table_base @ np.array(p["T_base_flange"])
        assert np.all(np.abs(flange[:2, 3]) <= 0.15 + 1e-4)


def test_a_result_the_app_would_refuse_exits_4(tmp_path, capsys):
    out = tmp_path / "far.json"
    code = cli.main(["calibrate", "--fake", "--poses", "4", "--out", str(out), "--set",
                     "sim.table_offset_xyz_m=[0.05, 0.05, 0.0]"])
    assert code == 4 and out.is_file()  # written (it is the measurement), and said why it cannot be used
    assert f"the app will refuse this file: {out}: T_base_table: the table is 7.1 cm" in capsys.readouterr().err


# --------------------------------------------------------------------------- loading


def _good_doc() -> dict:
    X = homogeneous(np.eye(3), (0.0, -0.07, 0.03))
    T = homogeneous(np.eye(3), (0.5, 0.0, 0.0))
    return {"format": "tso-app camera calibration", "format_version": 1, "created": "2025-01-01T00:00:00+00:00",
            "mount": "wrist", "camera": {"serial": "x", "width": 1280, "height": 720, "fx": 894.0, "fy": 894.0,
                                         "cx": 640.0, "cy": 360.0, "distortion": [0, 0, 0, 0, 0]},
            "T_flange_camera": X.tolist(), "T_base_table": T.tolist()}


def _load(path, cfg):
    return load_calibration(path, nominal_T_base_table=cfg.table.T_base_table, camera_intrinsics=cfg.camera.config_intrinsics,
                            mount=cfg.camera.mount)


def _broken(tmp_path, change) -> str:
    doc = _good_doc()
    change(doc)
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(doc))
    return path


def test_good_file_loads(tmp_path, cfg):
    path = _broken(tmp_path, lambda d: None)
    cal = _load(path, cfg)
    assert np.allclose(cal.T_base_table, cfg.table.T_base_table) and cal.T_base_camera is None
    record = cal.to_dict()
    assert record["sha256"] == cal.sha256 and record["file"] == str(path.resolve())


def _rotated_table(d, deg):
    T = np.array(d["T_base_table"])
    T[:3, :3] = rpy_matrix(0.0, math.radians(deg), 0.0)
    d["T_base_table"] = T.tolist()


BROKEN = {
    "missing file": (None, None, "not found"),
    "invalid json": ("{ not json", None, "not valid JSON"),
    "non-orthonormal rotation": (lambda d: d["T_flange_camera"][0].__setitem__(0, 1.1), "T_flange_camera", "orthonormal"),
    "non-finite entry": (lambda d: d["T_base_table"][1].__setitem__(3, float("nan")), "T_base_table", "non-finite"),
    "wrist camera far from the flange": (lambda d: d["T_flange_camera"][2].__setitem__(3, 0.35), "T_flange_camera",
                                         "from the flange"),
    "table 6 cm off": (lambda d: d["T_base_table"][0].__setitem__(3, 0.56), "T_base_table", "6.0 cm"),
    "table tilted 6 deg": (lambda d: _rotated_table(d, 6.0), "T_base_table", "6.0 deg"),
    "intrinsics 3 % off": (lambda d: d["camera"].__setitem__("fx", 894.0 * 1.03), "camera.fx", "3.0%"),
}


@pytest.mark.parametrize("case", list(BROKEN))
def test_a_broken_file_is_refused_naming_the_file_and_field(case, tmp_path, cfg):
    change, field, words = BROKEN[case]
    if case == "missing file":
        path = tmp_path / "nope.json"
    elif isinstance(change, str):
        path = tmp_path / "cal.json"
        path.write_text(change)
    else:
        path = _broken(tmp_path, change)
    with pytest.raises(CalibrationError) as e:
        _load(path, cfg)
    assert e.value.file == str(path) and e.value.field == field
    assert words in str(e.value) and "\n" not in e.value.line() and e.value.line().startswith(str(path))
    # The app's door: the same problem as a one-line BadInput (exit 2).
    from tso_app.cell import calibration_from_file
    from tso_app.errors import BadInput

    with pytest.raises(BadInput) as b:
        calibration_from_file(cfg, path)
    assert b.value.file == str(path) and words in str(b.value)


def test_a_file_for_the_other_mount_is_refused(tmp_path, cfg):
    path = _broken(tmp_path, lambda d: d.__setitem__("mount", "fixed"))
    with pytest.raises(CalibrationError, match="fixed camera") as e:
        _load(path, cfg)
    assert e.value.field == "mount"


# --------------------------------------------------------------------------- target colour


def test_target_color_writes_a_config_copy_whose_mask_finds_the_target(tmp_path, config_file, capsys):
    from tso_app.config import load_config

    src = config_file(  # start from ranges that find nothing, so only the new ones can
        'target_hsv_low = [0, 120, 70]', 'target_hsv_low = [90, 120, 70]', name="mine.toml")
    text = src.read_text().replace("target_hsv_low2 = [170, 120, 70]", "target_hsv_low2 = [100, 120, 70]")
    text = text.replace("target_hsv_high = [10, 255, 255]", "target_hsv_high = [100, 255, 255]")
    text = text.replace("target_hsv_high2 = [179, 255, 255]", "target_hsv_high2 = [110, 255, 255]")
    src.write_text(text)
    before = src.read_text()
    out = tmp_path / "copy.toml"
    assert cli.main(["calibrate", "--fake", "--target-color", "--config", str(src), "--config-out", str(out),
                     "--json", "--set", "camera.width=640", "--set", "camera.height=360", "--set", "camera.fx=447.0",
                     "--set", "camera.fy=447.0", "--set", "camera.cx=320.0", "--set", "camera.cy=180.0"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert src.read_text() == before  # the user's config is untouched
    new = load_config(out)
    assert summary["pixels"] > 200 and (out.parent / "copy_mask.png").is_file()
    # The same frame: the new ranges find what the packaged (red) ranges find, the old ones nothing.
    from calibration.target_color import HsvRanges, mask_of
    from tso_app.cell.session import build_session

    session = build_session(new, fake=True, mode="arm", env="env1")
    session.connect()
    session.begin_episode("env1", 0, 0, 1)
    session.go_home()
    frame = session.camera.capture()
    session.close()
    f, d = new.features, load_config(None).features
    mine = mask_of(frame.color, HsvRanges(f.target_hsv_low, f.target_hsv_high, f.target_hsv_low2, f.target_hsv_high2))
    ref = mask_of(frame.color, HsvRanges(d.target_hsv_low, d.target_hsv_high, d.target_hsv_low2, d.target_hsv_high2))
    old = mask_of(frame.color, HsvRanges((90, 120, 70), (100, 255, 255), (100, 120, 70), (110, 255, 255)))
    assert ref.sum() > 200 and old.sum() < 0.05 * ref.sum()
    assert (mine & ref).sum() / (mine | ref).sum() > 0.8
    assert out.read_text().count("\n") == before.count("\n")  # comments and layout kept
    assert cli.main(["calibrate", "--fake", "--target-color", "--config", str(src), "--config-out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{out}: --config-out: exists; it is never overwritten" in err and out.read_text().count("\n") == before.count("\n")
