"""``tso-app calibrate``: camera-to-table calibration with a ChArUco board.

Modes (one per call):

- default: the robot visits ``--poses`` poses around the observation pose (each one planned
  and gated like a push; ``--manual``: a person moves the arm and presses Enter), the board is
  detected in each frame, the mount comes from hand-eye calibration (eye-in-hand for the
  wrist D415; ``--mount fixed``: eye-to-hand with the board held by the tool, then one frame
  of the board lying on the table) and the table from the board plus a depth-plane fit. The
  calibration file goes to ``--out`` (an existing one is kept as a backup), its report beside
  it. ``--fake`` (or twin drivers in the config) calibrates the twin, starting from the nominal
  values only, and says how far the result is from the twin's truth.
- ``--print-board FILE.png``: a printable board at true scale (never overwrites).
- ``--touch``: the table touched with the tool (``tso_app.runtime.touch``) at [calibration]
  touch_points points and compared with the calibration's table plane; beyond
  touch_tolerance_mm the calibration is refused (exit 4) unless the touched plane is written
  into it (``--write-table``, or yes at the prompt; the old file is kept as a backup).
  ``--fake``: the UR5e driver over ur-rtde against the UR controller emulator's twin, whose
  table [sim] table_offset_xyz_m may move.
- ``--target-color``: the target's HSV ranges from a frame with it on the table, written into
  a copy of the config (never the config itself), with a mask picture to check. On the real
  cell it first connects to the arm and refuses (exit 4, one line) unless the arm is at the
  observation pose: the view is only trusted from there.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from tso_app.runtime import prompt
from tso_app.commands import positive, seed
from tso_app.errors import BadInput, OperatorStopped
from tso_app.runtime.outputs import NAME_ROOM, check_output
from tso_app.runtime.record import dumps
from tso_app.runtime.stopping import hold_signals

if TYPE_CHECKING:
    from tso_app.config import AppConfig

EXIT_STOPPED = 4  # DESIGN.md: stopped for a person to look
TWIN_DEPTH_NOISE = 0.002  # m; --fake renders depth with this much noise unless told otherwise


def _nonnegative_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"{v} must be finite and >= 0")
    return v


def _pixel(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*,\s*(\d+)\s*", text)
    if not m:
        raise argparse.ArgumentTypeError(f"{text!r}: expected U,V (pixel column, row), e.g. 640,360")
    return int(m.group(1)), int(m.group(2))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    what = parser.add_mutually_exclusive_group()
    what.add_argument("--print-board", metavar="FILE.png", default=None,
                      help="write a printable board at true scale (never overwrites) and stop")
    what.add_argument("--target-color", action="store_true",
                      help="find the target's colour on the table and write its HSV ranges into a config copy")
    what.add_argument("--touch", action="store_true",
                      help="touch the bare table with the tool at a few points and compare their plane with the "
                           "calibration's table (exit 4 beyond [calibration] touch_tolerance_mm)")
    parser.add_argument("--dpi", type=_nonnegative_float, default=300.0, help="--print-board resolution (default 300)")
    parser.add_argument("--fake", action="store_true", help="calibrate the MuJoCo twin instead of the real cell")
    parser.add_argument("--mount", choices=("wrist", "fixed"), default=None,
                        help="camera mount (default: [camera] mount)")
    parser.add_argument("--poses", type=positive, default=None, help="robot poses to visit (default: [calibration] poses)")
    parser.add_argument("--manual", action="store_true",
                        help="a person moves the arm to each pose and presses Enter (twin: simulated)")
    parser.add_argument("--out", metavar="FILE", default=None,
                        help="calibration file (default: [calibration] file, else ./calibration.json); "
                             "an existing one is kept as a backup")
    parser.add_argument("--json", action="store_true", help="end stdout with one JSON line of the results")
    parser.add_argument("--no-plane", action="store_true", help="take the table from the board alone (no depth plane)")
    parser.add_argument("--depth-noise", type=_nonnegative_float, default=None,
                        help=f"twin: depth noise standard deviation, m (default {TWIN_DEPTH_NOISE})")
    parser.add_argument("--image-noise", type=_nonnegative_float, default=0.0,
                        help="twin: colour noise standard deviation, grey levels (default 0)")
    parser.add_argument("--seed", type=seed, default=0, help="twin: noise and view jitter seed (default 0)")
    parser.add_argument("--config-out", metavar="FILE", default=None,
                        help="--target-color: the config copy (default: <config>.target.toml beside the config)")
    parser.add_argument("--pixel", type=_pixel, default=None,
                        help="--target-color: a pixel U,V on the target (instead of a click or the automatic pick)")
    parser.add_argument("--yes", action="store_true", help="--target-color: accept the target found without asking")
    parser.add_argument("--calibration", metavar="FILE", default=None,
                        help="--touch: the calibration file to compare (default: [calibration] file; the twin "
                             "without one: the config's nominal [table])")
    parser.add_argument("--write-table", action="store_true",
                        help="--touch: write the touched table into the calibration file without asking (the old "
                             "file is kept as a backup)")


def run(args: argparse.Namespace, cfg: AppConfig) -> int:
    if args.print_board:
        return _print_board(args, cfg)
    if args.target_color:
        return _target_color(args, cfg)
    if args.touch:
        return _touch(args, cfg)
    for flag, given in (("--calibration", args.calibration), ("--write-table", args.write_table)):
        if given:
            raise BadInput("is for --touch", field=flag)
    return _calibrate(args, cfg)


# --------------------------------------------------------------------------- board


def _print_board(args: argparse.Namespace, cfg: AppConfig) -> int:
    from calibration.board import write_printable_board
    from tso_app.cell import board_spec

    path = Path(args.print_board)
    if path.suffix.lower() != ".png":
        raise BadInput("must end in .png", field="--print-board", value=str(path))
    check_output(path, "--print-board")  # never over an existing file, a link or a device
    if not 50 <= args.dpi <= 2400:
        raise BadInput("must be in [50, 2400]", field="--dpi", value=str(args.dpi))
    spec = board_spec(cfg)
    try:
        info = write_printable_board(spec, path, args.dpi)
    except FileExistsError:
        raise BadInput("exists; a board file is never overwritten, choose another name", file=path) from None
    print(f"tso-app calibrate: {spec.describe()} -> {path}")
    print(f"  print at 100 % ({info['dpi']:.1f} dpi): sheet {info['width_mm']:.0f} x {info['height_mm']:.0f} mm, "
          f"squares {spec.size[0] * 1000:.0f} x {spec.size[1] * 1000:.0f} mm; measure a square and set "
          "[calibration] board_square_m to what you measure")
    if args.json:
        print(dumps(info))
    return 0


# --------------------------------------------------------------------------- calibration


def _fake(args, cfg) -> bool:
    return args.fake or cfg.robot.driver == "twin"  # as run decides: the twin cell unless a real robot is named


def _out_path(args, cfg) -> Path:
    if args.out:
        return Path(args.out)
    if cfg.calibration.path is not None:
        return cfg.resolve_path(cfg.calibration.path)
    return Path("calibration.json")


def _truth_errors(result, truth: dict) -> dict:
    from calibration.transforms import pose_difference

    out = {}
    for key, T, T_true in (("mount", result.T_mount, truth["T_mount"]),
                           ("table", result.T_base_table, truth["T_base_table"]),
                           ("table_board_only", result.T_base_table_board, truth["T_base_table"])):
        dp, dr = pose_difference(T, T_true)
        out[key] = {"mm": round(dp * 1000, 4), "deg": round(math.degrees(dr), 4)}
    return out


def _calibrate(args: argparse.Namespace, cfg: AppConfig) -> int:
    from calibration.file import CalibrationError, calibration_document, load_calibration, write_calibration
    from calibration.report import write_report
    from calibration.solve import CalibrationFailed, SolveOptions, calibrate
    from tso_app.cell import calibration_procedure as proc
    from tso_app.cell import board_spec
    from tso_app.cell import make_planner

    t_start = time.perf_counter()
    mount = args.mount or cfg.camera.mount
    want = args.poses or cfg.calibration.poses
    if want < 3:
        raise BadInput("must be >= 3 (hand-eye calibration needs three poses)", field="--poses", value=str(want))
    fake = _fake(args, cfg)
    if not fake:
        from tso_app.cell import check_real_arm_camera

        check_real_arm_camera(cfg, cfg.robot.driver, cfg.camera.driver)
    if not fake and (args.depth_noise is not None or args.image_noise):
        raise BadInput("is for the twin; add --fake", field="--depth-noise" if args.depth_noise is not None
                       else "--image-noise")
    if args.manual and not fake and not sys.stdin.isatty():
        raise BadInput("needs a terminal to answer the prompts (stdin is not a TTY)", field="--manual")
    if not fake and not args.manual and not sys.stdin.isatty():
        raise BadInput("the real arm visits the calibration poses only after a person confirms, and stdin is not a "
                       "terminal", field="calibrate")
    # Before the poses: an existing calibration is kept as a backup, and the report goes to a
    # folder beside it (both names longer than the file's).
    out_path = check_output(_out_path(args, cfg), "--out" if args.out else "[calibration] file", keep_old=True,
                            room=NAME_ROOM)
    spec = board_spec(cfg)
    stream = sys.stderr if args.json else sys.stdout

    def log(text: str) -> None:
        print(text, file=stream, flush=True)

    noise = TWIN_DEPTH_NOISE if args.depth_noise is None else args.depth_noise
    cell = proc.twin_cell(cfg, mount, spec, depth_noise=noise, color_noise=args.image_noise,
                                                      seed=args.seed) if fake else proc.real_cell(cfg, mount)
    from tso_app.cell.session import FIRST_MOTION_SCALE

    # Nominal table: the safety box the gate checks is drawn around it. The real arm goes slowly.
    planner = make_planner(cfg, speed_scale=1.0 if fake else FIRST_MOTION_SCALE)
    q_home = cfg.robot.home_joints
    log(f"tso-app calibrate: {mount} camera on the {'twin' if fake else 'real cell'}, {spec.describe()}, "
        f"{want} poses{' (manual)' if args.manual else ''}")
    t_visit = time.perf_counter()
    try:
        cell.robot.connect()
        targets = proc.target_flange_poses(cfg, cell, spec, planner, want, seed=args.seed)
        if not fake and not args.manual:
            prompt.go(f"the arm visits up to {want} poses around the observation pose at {FIRST_MOTION_SCALE:.0%} "
                      "speed, each planned and gated; keep a hand on the emergency stop. Enter = go, q = stop ",
                      "the prompt before moving", proc.stdin_ask)
        skipped: list[str] = []
        if args.manual:
            ask = proc.stdin_ask if sys.stdin.isatty() else (lambda prompt: "")
            simulated = proc.simulated_manual_joints(planner, targets, want, q_home, cfg.motion,
                                                     include_home=mount == "wrist") if fake else None
            captures = proc.visit_manual(cell, want, ask, log, simulated)
        else:
            captures, skipped = proc.visit_generated(cell, planner, targets, want, q_home, cfg.motion,
                                                     cfg.camera.timeout_s, log, capture_home=mount == "wrist")
        table_capture = None
        if mount == "fixed":
            if not fake:
                prompt.ask("take the board off the tool, lay it on the table where [calibration] says, move the "
                           "arm out of the camera's view, press Enter (q = stop) ", "the board-on-the-table prompt",
                           proc.stdin_ask)
            cell.place_board_on_table()
            table_capture = cell.camera.capture(cfg.camera.timeout_s)
    except OperatorStopped as e:  # q, the end of input or a terminal gone at a prompt
        print(f"tso-app calibrate: {e}; no calibration written", file=sys.stderr)
        return EXIT_STOPPED
    finally:
        # Ctrl-C, SIGTERM, SIGHUP (Interrupted): the arm is stopped first (exit 130 / 143 / 129)
        with hold_signals(raise_after=True):
            try:
                cell.robot.stop()
            finally:
                try:
                    cell.camera.stop()
                finally:
                    if not fake:
                        cell.robot.disconnect()
    t_solve = time.perf_counter()
    if len(captures) < 3:
        print(f"tso-app calibrate: {len(captures)} poses captured, need at least 3 "
              f"({len(skipped)} skipped: {'; '.join(skipped)[:300]})", file=sys.stderr)
        return EXIT_STOPPED
    try:
        result = calibrate(mount, captures, spec, cell.intrinsics, cell.distortion,
                           (cfg.table.size_x, cfg.table.size_y), table_capture=table_capture,
                           options=SolveOptions(plane=not args.no_plane))
    except CalibrationFailed as e:
        print(f"tso-app calibrate: {e}", file=sys.stderr)
        return EXIT_STOPPED
    t_done = time.perf_counter()
    truth = _truth_errors(result, cell.truth) if cell.truth else None
    timings = {"total_s": round(t_done - t_start, 2), "setup_s": round(t_visit - t_start, 2),
               "poses_s": round(t_solve - t_visit, 2), "solve_s": round(t_done - t_solve, 2)}
    extra = {"timings": timings}
    if truth is not None:
        extra["twin"] = {"truth_error": truth, "depth_noise_m": noise, "image_noise": args.image_noise, "T_mount_true": cell.truth["T_mount"].tolist(),
                         "T_base_table_true": cell.truth["T_base_table"].tolist()}
    doc = calibration_document(result, serial=cell.serial, board=spec, source="twin" if fake else "real cell",
                               poses_T_base_flange=[c.T_base_flange for c in captures], extra=extra)
    px, mm, deg = result.rms("residual_px"), result.rms("residual_mm"), result.rms("residual_deg")
    correction_mm = result.plane_correction()[0] * 1000.0 if result.plane is not None else None
    refused = "; ".join(reason for _, reason in cfg.calibration.pass_mark().problems(px, mm, deg, correction_mm))
    backup = None if refused else write_calibration(out_path, doc)
    mount_key = "T_flange_camera" if mount == "wrist" else "T_base_camera"
    header = ([f"REFUSED: {refused}; no calibration file written"] if refused else []) + [
              f"calibration file: {out_path}{' (not written)' if refused else ''}",
              f"created: {doc['created']}  source: {doc['source']}  mount: {mount}",
              f"camera: {cell.serial}, {cell.intrinsics.width}x{cell.intrinsics.height}",
              f"board: {spec.describe()}", f"method: {dumps(result.method)}"]
    footer = []
    if result.plane is not None:
        dp, dr = result.plane_correction()
        footer.append(f"table plane: {result.plane.inliers} of {result.plane.points} depth points, RMS "
                      f"{result.plane.rms * 1000:.2f} mm; moved the board's table pose by {dp * 1000:.2f} mm / "
                      f"{math.degrees(dr):.3f} deg")
    footer += [f"skipped: {s}" for s in skipped] + list(result.notes)
    if truth is not None:
        footer.append("twin truth error: " + "; ".join(f"{k} {v['mm']:.3f} mm / {v['deg']:.4f} deg"
                                                       for k, v in truth.items()))
    report = write_report(out_path, result, spec, cfg.safety.workspace_box, header, footer)

    log(f"tso-app calibrate: {result.poses_used} of {len(captures)} poses used, residual {px:.3f} px / {mm:.3f} mm / "
        f"{deg:.4f} deg (hand-eye {result.hand_eye.method} + refinement)")
    if refused:
        kept = f"; {out_path} is left as it is" if out_path.exists() else ""
        print(f"tso-app calibrate: refused by the pass mark: {refused}; no calibration written{kept} (report in "
              f"{report})", file=sys.stderr)
        if truth is not None:
            log("tso-app calibrate: against the twin's truth: " + "; ".join(
                f"{k} {v['mm']:.3f} mm / {v['deg']:.4f} deg" for k, v in truth.items() if k != "table_board_only"))
        if args.json:
            print(dumps({"file": None, "refused": refused, "residual_px": round(px, 4), "residual_mm": round(mm, 4),
                         "residual_deg": round(deg, 5), "table_correction_mm": None if correction_mm is None
                         else round(correction_mm, 4), "report": str(report), "timings": timings,
                         **({"twin_truth_error": truth} if truth is not None else {})}))
        return EXIT_STOPPED
    if backup is not None:
        log(f"tso-app calibrate: the previous {out_path.name} is kept as {backup}")
    log(f"tso-app calibrate: wrote {out_path} (report in {report})")
    if truth is not None:
        log("tso-app calibrate: against the twin's truth: " + "; ".join(
            f"{k} {v['mm']:.3f} mm / {v['deg']:.4f} deg" for k, v in truth.items() if k != "table_board_only"))
    code = 0
    try:  # the file must be one the app accepts for this config
        # against [camera]'s numbers (the twin, or intrinsics = "config"), else the device's own
        by_config = fake or cfg.camera.intrinsics == "config"
        load_calibration(out_path, nominal_T_base_table=cfg.table.T_base_table,
                         camera_intrinsics=cfg.camera.config_intrinsics if by_config else cell.intrinsics,
                         mount=cfg.camera.mount if args.mount is None else mount, pass_mark=cfg.calibration.pass_mark())
    except CalibrationError as e:
        print(f"tso-app calibrate: the app will refuse this file: {e.line()}", file=sys.stderr)
        code = EXIT_STOPPED
    if args.json:
        summary = {"file": str(out_path), mount_key: result.T_mount.tolist(), "T_base_table": result.T_base_table.tolist(),
                   "poses_used": result.poses_used, "residual_px": round(px, 4), "residual_mm": round(mm, 4),
                   "residual_deg": round(deg, 5), "backup": None if backup is None else str(backup),
                   "report": str(report), "timings": timings}
        if truth is not None:
            summary["twin_truth_error"] = truth
        print(dumps(summary))
    return code


# --------------------------------------------------------------------------- touch-off


def _touch(args: argparse.Namespace, cfg: AppConfig) -> int:
    import json

    import numpy as np

    from calibration.file import load_calibration, write_calibration
    from hardware.factory import make_robot
    from tso_app import cell
    from tso_app.cell.session import FIRST_MOTION_SCALE
    from tso_app.cell.calibration import touch_planners
    from tso_app.runtime.touch import TouchFailed, touch_table

    fake = _fake(args, cfg)
    c = cfg.calibration
    path = Path(args.calibration) if args.calibration else (cfg.resolve_path(c.path) if c.path is not None else None)
    if path is None and not fake:
        raise BadInput("the real cell's table is compared with its calibration file: run tso-app calibrate first, then "
                       "set it here or pass --calibration FILE", file=cfg.origin("calibration", "file"),
                       field="[calibration] file")
    if args.write_table and path is None:
        raise BadInput("there is no calibration file to write the table into (pass --calibration FILE)",
                       field="--write-table")
    if not fake:
        if cfg.robot.driver != "ur5e":
            raise BadInput("the touch-off needs the UR5e (its TCP force); set ur5e here, or add --fake",
                           file=cfg.origin("robot", "driver"), field="[robot] driver")
        if not sys.stdin.isatty():
            raise BadInput("the real arm touches the table only after a person confirms, and stdin is not a terminal",
                           field="calibrate --touch")
    calibration = (cell.calibration_from_file(cfg, path, device=not fake and cfg.camera.intrinsics == "device")
                   if path is not None else None)
    T_believed = calibration.T_base_table if calibration is not None else np.asarray(cfg.table.T_base_table, float)
    believed = f"the calibration's ({path})" if path is not None else "the config's nominal [table]"
    stream = sys.stderr if args.json else sys.stdout

    def log(text: str) -> None:
        print(text, file=stream, flush=True)

    closers = []
    host = None
    if fake:
        from hardware.sim.ur_controller import EmulatorPortsBusy, start_emulator

        host = "127.0.0.1"
        try:
            emulator = start_emulator(cell.ur_emulator_settings(cfg), host)
        except EmulatorPortsBusy as e:
            raise BadInput(str(e), field="calibrate --touch --fake") from None
        closers.append(emulator.stop)
    try:
        robot = make_robot("ur5e", cell.ur5e_settings(cfg, host=host))
        scale = 1.0 if fake else FIRST_MOTION_SCALE
        search = c.touch_search_mm / 1000.0
        log(f"tso-app calibrate --touch: {c.touch_points} points on the {'twin (UR controller emulator)' if fake else 'real cell'}"
            f", {c.touch_speed_mm_s:g} mm/s down to {c.touch_force_n:g} N, against {believed}")
        try:
            robot.connect()
            log(f"  robot {robot.connect_checks}")
            planner, touch_planner = touch_planners(cfg, T_believed, scale, robot.kinematics)
            home = np.asarray(cfg.robot.home_joints, dtype=float)
            if not fake:
                prompt.go(f"the arm goes to the observation pose, then touches the bare table at {c.touch_points} points "
                          f"at {c.touch_speed_mm_s:g} mm/s (clear the table; keep a hand on the emergency stop). Enter = "
                          "go, q = stop ", "the prompt before moving", _stdin_ask)
            if float(np.max(np.abs(robot.joint_positions() - home))) > math.radians(0.05):
                plan = planner.plan_joint_move(robot.joint_positions(), home)
                if not plan.ok:
                    raise TouchFailed(f"the move to the observation pose: {plan.reason}")
                robot.execute(plan.trajectory)
            result = touch_table(robot, planner, touch_planner, T_believed, home=home, points=c.touch_points,
                                 radius=c.touch_radius_m, speed=c.touch_speed_mm_s / 1000.0, force_n=c.touch_force_n,
                                 search=search, fingertip_radius=cfg.robot.fingertip_radius,
                                 tolerance_mm=c.touch_tolerance_mm, log=log)
        except TouchFailed as e:
            print(f"tso-app calibrate --touch: {e}; nothing written", file=sys.stderr)
            return EXIT_STOPPED
        except OperatorStopped as e:
            print(f"tso-app calibrate --touch: {e}; nothing written", file=sys.stderr)
            return EXIT_STOPPED
        finally:
            with hold_signals(raise_after=True):
                try:
                    robot.stop()
                finally:
                    robot.disconnect()
    finally:
        for close in closers:
            close()

    verdict = "agrees" if result.agrees else "REFUSED"
    log(f"tso-app calibrate --touch: the touched table is {result.centre_offset_mm:+.2f} mm from {believed} at its "
        f"centre, tilted {result.tilt_deg:.3f} deg (points {result.rms_mm:.2f} mm RMS about their plane; worst "
        f"{result.worst_mm:.2f} mm, tolerance {result.tolerance_mm:g} mm): {verdict}")
    written = backup = None
    if path is not None and not result.agrees:
        write = args.write_table
        if not write and sys.stdin.isatty():
            try:
                answer = prompt.ask(f"write the touched table into {path} (the old file is kept as a backup)? [y/N] ",
                                    "the prompt to write the table", _stdin_ask)
            except OperatorStopped:
                answer = ""
            write = answer.strip().lower() in ("y", "yes")
        if write:
            doc = json.loads(path.read_text())
            doc["T_base_table"] = [[float(v) for v in row] for row in result.corrected_table(T_believed)]
            doc["touch"] = {**result.to_dict(), "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                            "T_base_table_before": [[float(v) for v in row] for row in T_believed]}
            backup = write_calibration(path, doc)
            load_calibration(path, nominal_T_base_table=cfg.table.T_base_table, camera_intrinsics=calibration.intrinsics,
                             mount=cfg.camera.mount)  # the app still accepts it
            written = path
            log(f"tso-app calibrate --touch: wrote the touched table into {path}" +
                (f" (the previous one is kept as {backup})" if backup else ""))
        else:
            log(f"tso-app calibrate --touch: {path} left as it is; --write-table writes the touched table into it")
    if args.json:
        print(dumps({**result.to_dict(), "compared_with": str(path) if path else "[table]",
                     "written": str(written) if written else None, "backup": str(backup) if backup else None,
                     "robot_kinematics": robot.kinematics_report}))
    return 0 if result.agrees or written else EXIT_STOPPED


def _stdin_ask(question: str) -> str:
    from tso_app.cell import calibration_procedure as proc

    return proc.stdin_ask(question)


# --------------------------------------------------------------------------- target colour


_HSV_KEYS = ("target_hsv_low", "target_hsv_high", "target_hsv_low2", "target_hsv_high2")


def config_with_hsv(text: str, ranges) -> str:
    """The config text with the four [features] target_hsv_* values replaced (comments and
    everything else kept)."""
    values = dict(zip(_HSV_KEYS, (ranges.low, ranges.high, ranges.low2, ranges.high2)))
    for key, v in values.items():
        pattern = re.compile(rf"^(\s*{key}\s*=\s*)\[[^\]]*\]", re.MULTILINE)
        text, n = pattern.subn(lambda m: f"{m.group(1)}[{v[0]}, {v[1]}, {v[2]}]", text, count=1)
        if n != 1:
            raise BadInput("has no [features] line to replace", field=key)
    return text


def _click(color_rgb) -> tuple[int, int] | None:
    """A click on the image in a window (tkinter), or None when there is no display."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return None
    try:
        import tkinter as tk
    except ImportError:
        return None
    import tempfile

    import cv2

    h, w = color_rgb.shape[:2]
    scale = min(1.0, 1200 / w)
    img = cv2.resize(color_rgb, (int(w * scale), int(h * scale)))
    with tempfile.NamedTemporaryFile(suffix=".png", delete=False) as f:
        cv2.imwrite(f.name, cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        name = f.name
    picked: list[tuple[int, int]] = []
    try:
        root = tk.Tk()
    except tk.TclError:
        return None
    root.title("click on the target (close the window to pick automatically)")
    photo = tk.PhotoImage(file=name)
    label = tk.Label(root, image=photo)
    label.pack()

    def on_click(event):
        picked.append((int(event.x / scale), int(event.y / scale)))
        root.destroy()

    label.bind("<Button-1>", on_click)
    root.mainloop()
    os.unlink(name)
    return picked[0] if picked else None


class NotAtObservationPose(Exception):
    """The arm is elsewhere than the observation pose: the view cannot be trusted (exit 4)."""


def arm_at_observation_pose(cfg) -> np.ndarray:
    """Connect to the arm ([robot] driver), read its joints and its flange pose (the driver's
    kinematics: the UR5e's fitted to its controller), disconnect; NotAtObservationPose (one
    line) unless every joint is within [robot] start_tolerance_deg of home_joints_deg. Returns
    T_base_flange. Hardware faults (no controller, the wrong arm) come through as they are
    (exit 3)."""
    import numpy as np

    from hardware.factory import make_robot
    from hardware.ur5e.dh import JOINT_NAMES
    from tso_app import cell

    robot = make_robot(cfg.robot.driver, cell.robot_settings(cfg, cfg.robot.driver))
    try:
        robot.connect()
        q = np.asarray(robot.joint_positions(), dtype=float)
        T_base_flange = np.asarray(robot.flange_pose(), dtype=float)
    finally:
        robot.disconnect()
    off = np.abs(q - cfg.robot.home_joints)
    j = int(np.argmax(off))
    if off[j] > cfg.robot.start_tolerance:
        raise NotAtObservationPose(
            f"the arm is not at the observation pose: {JOINT_NAMES[j]} is {math.degrees(off[j]):.1f} deg from [robot] "
            f"home_joints_deg (tolerance {cfg.robot.start_tolerance_deg:g} deg), so the camera does not look where the "
            f"view is taken from: move it there (tso-app home), then try again")
    return T_base_flange


def _real_target_frame(cfg):
    """A frame of the real camera, and its pose in the table frame with the arm at the
    observation pose, checked on the arm (the colour is all this needs; the pose only keeps
    the search on the table)."""
    import numpy as np

    from hardware.factory import make_camera
    from hardware.ur5e.model import T_flange_camera
    from tso_app import cell

    calibration = (cell.calibration_from_file(cfg, device=cfg.camera.intrinsics == "device") if cfg.calibration.path
                   else cell.twin_calibration(cfg))
    T_base_flange = arm_at_observation_pose(cfg)
    if cfg.camera.mount == "wrist":
        T_base_camera = T_base_flange @ (calibration.T_flange_camera if calibration.T_flange_camera
                                    is not None else T_flange_camera(cell.arm_spec(cfg)))
    else:
        T_base_camera = calibration.T_base_camera
    camera = make_camera(cfg.camera.driver, cell.camera_settings(cfg, cfg.camera.driver))
    try:
        camera.start()
        frame = camera.capture(cfg.camera.timeout_s)
    finally:
        camera.stop()
    return frame, np.linalg.inv(calibration.T_base_table) @ T_base_camera


def _target_color(args: argparse.Namespace, cfg: AppConfig) -> int:
    import cv2
    import numpy as np

    from calibration.target_color import TargetNotFound, find_target, hsv_ranges, mask_of, mask_picture
    from tso_app.config import load_config

    src = cfg.source
    if src is None:
        raise BadInput("the config has no file to copy; pass --config PATH", field="--target-color")
    from tso_app.config import default_config_path

    if args.config_out:
        out = Path(args.config_out)
    elif src == default_config_path().resolve():  # the packaged default: not beside the install
        out = Path.cwd() / "config.target.toml"
    else:
        out = src.with_name(f"{src.stem}.target.toml")
    try:
        itself = out.exists() and out.resolve() == src.resolve()
    except (OSError, RuntimeError):  # a loop, a name too long: check_output names it
        itself = False
    if itself:
        raise BadInput("is the config itself; the config is never overwritten", file=out, field="--config-out")
    check_output(out, "--config-out")  # never over an existing file
    # The mask picture beside it is this command's own, redrawn each try: never a link or a device.
    check_output(out.with_name(f"{out.stem}_mask.png"), "--config-out", keep_old=True)
    fake = _fake(args, cfg)
    if fake:
        from tso_app.cell.session import build_session

        session = build_session(cfg, fake=True, mode="arm", env=cfg.episode.env)
        try:
            session.connect()
            session.begin_episode(cfg.episode.env, args.seed, 0, 1)
            session.go_home()
            frame = session.camera.capture(cfg.camera.timeout_s)
            T_table_camera = session.perception.camera_pose_in_table()
            # The twin's stand-in for a person clicking on the target: its top face's centre.
            w = session.twin.world
            T_obj = w.object_pose(w.target_name)
            top = T_obj[:3, 3] + T_obj[:3, 2] * w.scene.target.half_size[2]
            p_cam = np.linalg.inv(T_table_camera) @ np.append(top, 1.0)
            uv = frame.intrinsics.matrix() @ p_cam[:3]
            twin_click = (int(round(uv[0] / uv[2])), int(round(uv[1] / uv[2])))
        finally:
            session.close()
    else:
        try:
            frame, T_table_camera = _real_target_frame(cfg)
        except NotAtObservationPose as e:
            print(f"tso-app calibrate: {e}", file=sys.stderr)
            return EXIT_STOPPED
        twin_click = None
    # The table's outline in the image: the target is looked for there only.
    from calibration.plane import depth_points

    K = frame.intrinsics.matrix()
    P = depth_points(frame.depth, K, T_table_camera, stride=1).reshape(-1, 3)
    valid = np.zeros(frame.depth.shape, bool)
    ok = frame.depth > 0
    inside = (np.abs(P[:, 0]) < cfg.table.size_x / 2) & (np.abs(P[:, 1]) < cfg.table.size_y / 2)
    valid[ok] = inside
    pixel = args.pixel or (twin_click if fake else None if args.yes else _click(frame.color))
    try:
        mask = find_target(frame.color, valid=valid if pixel is None else None, pixel=pixel)
    except TargetNotFound as e:
        print(f"tso-app calibrate: {e}", file=sys.stderr)
        return EXIT_STOPPED
    ranges = hsv_ranges(frame.color, mask)
    found = mask_of(frame.color, ranges) & valid
    picture_path = out.with_name(f"{out.stem}_mask.png")
    cv2.imwrite(str(picture_path), mask_picture(frame.color, found, ranges, "target mask with the new ranges"))
    print(f"tso-app calibrate: target found ({int(mask.sum())} pixels); with the new ranges the mask has "
          f"{int(found.sum())} pixels; check {picture_path}")
    if not (args.yes or fake or args.pixel):
        if not sys.stdin.isatty():
            raise BadInput("needs a terminal to confirm the target (or pass --yes / --pixel)", field="--target-color")
        try:
            right = prompt.yes(f"is the green outline in {picture_path} the target? [y/N] ", "the target prompt")
        except OperatorStopped as e:  # the end of input or a terminal gone
            print(f"tso-app calibrate: {e}; not written", file=sys.stderr)
            return EXIT_STOPPED
        if not right:
            print("tso-app calibrate: not written; try again with --pixel U,V on the target", file=sys.stderr)
            return EXIT_STOPPED
    text = config_with_hsv(src.read_text(), ranges)
    with open(out, "x") as f:  # "x": never over an existing file
        f.write(text)
    load_config(out)  # the copy must load (ranges valid, nothing else changed)
    print(f"tso-app calibrate: wrote {out} ([features] target_hsv_*: {list(ranges.low)}..{list(ranges.high)}, "
          f"{list(ranges.low2)}..{list(ranges.high2)}); use it with --config {out}")
    if args.json:
        print(dumps({"config": str(out), "mask_picture": str(picture_path), "target_hsv_low": ranges.low,
                          "target_hsv_high": ranges.high, "target_hsv_low2": ranges.low2,
                          "target_hsv_high2": ranges.high2, "pixels": int(found.sum())}))
    return 0
