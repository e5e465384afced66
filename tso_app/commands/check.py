"""``tso-app check``: the hardware-in-the-loop checklist, one step at a time.

Each step does its part, says what the person must look at, and asks pass / fail; the answers
and the pictures go into a report folder (``--out``). A failed step ends the check (exit 4)
with the report written. The steps, in order (HIL.md is the same list for a person):

1. the camera streams and the depth looks right (images saved);
2. the robot is connected, in remote control (before the calibration: the wrist camera's pose
   comes from the arm's joints); on the UR5e, the app's kinematics fitted to the controller's
   (the nominal and the fitted model's error printed; a fit that still disagrees fails it);
3. the calibration is loaded and measured on the board lying on the table (the twin renders it;
   on the real cell a person lays it there, and takes it away before step 6): its corners
   detected against where the calibration puts them from the arm's pose, in px, within
   [calibration] check_max_corner_px; the overlay is drawn on that image;
4. the safety limits in force equal the config (and the controller's tool settings the rod); on
   the UR5e, the controller's own safety limits probed: isJointsWithinSafetyLimits at each end
   of every joint's range (the others at the observation pose) and isPoseWithinSafetyLimits at
   the workspace box's eight corners; what it accepts is printed, for the person to compare with
   the pendant's Installation > Safety (no call returns the limits themselves);
5. a slow move to the observation pose (moves);
6. a dry-run push, planned and drawn on the image (does not move); a camera whose depth is too
   noisy for the features (policies.table_level.TableLevel.noise_problem) fails it;
7. one slow push in the air, the same push 5 cm above the table (moves);
8. one real push (moves; only with ``--push``);
9. the table touched with the tool (moves; only with ``--touch``; the UR5e): ``tso_app.runtime.touch``
   at [calibration] touch_points points of the bare table, their plane against the
   calibration's table; beyond touch_tolerance_mm it fails (``calibrate --touch`` can write
   the touched table into the calibration file).

``report.json`` says ``"status"``: running, passed, failed, stopped (the end of input or a
terminal gone at a prompt: exit 4), interrupted (Ctrl-C / SIGTERM / SIGHUP: the robot stopped,
exit 130 / 143 / 129) or error; ``"passed"`` is true only for a check that ran every step.

``--yes`` answers every prompt on the twin (``--fake``, ``--fake --rtde``); on the real arm
it answers only the steps that do not move it: the moving steps always ask.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Callable, NamedTuple

import numpy as np

from hardware.liveness import check_in
from tso_app.commands import robot_choice
from tso_app.errors import EXIT_ATTENTION, BadInput, Interrupted, OperatorStopped
from tso_app.runtime.record import dumps
from tso_app.runtime.stopping import hold_signals

if TYPE_CHECKING:
    from tso_app.config import AppConfig

AIR_HEIGHT = 0.05  # m: the in-air push runs this far above the planned one


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from tso_app.cell.drivers import real_robot_drivers

    where = parser.add_mutually_exclusive_group()
    where.add_argument("--fake", action="store_true", help="check the twin")
    where.add_argument("--robot", choices=real_robot_drivers(), default=None, help="check the real cell (default: the config's drivers)")
    parser.add_argument("--rtde", action="store_true", help="with --fake: the twin's arm through the UR controller emulator")
    parser.add_argument("--host", default=None, metavar="IP", help="the UR5e controller's address")
    parser.add_argument("--calibration", metavar="FILE", default=None, help="calibration file (default: [calibration] file)")
    parser.add_argument("--policy", metavar="DIR", default=None, help="policy bundle for the dry-run push")
    parser.add_argument("--baseline", choices=("random", "heuristic"), default=None, help="a baseline instead")
    parser.add_argument("--push", action="store_true", help="end with one real push (step 8)")
    parser.add_argument("--touch", action="store_true",
                        help="then touch the bare table with the tool and compare it with the calibration (step 9)")
    parser.add_argument("--yes", action="store_true",
                        help="answer the prompts (the twin: all; the real arm: only the steps that do not move it)")
    parser.add_argument("--out", metavar="DIR", default=None, help="report folder (default: a new one under [run] data_dir)")
    parser.add_argument("--json", action="store_true", help="end stdout with one JSON line of the results")
    from tso_app import liveview

    liveview.add_arguments(parser)


class Step(NamedTuple):
    name: str
    look: str  # what the person must look at
    moves: bool
    run: Callable[["Checklist"], str]  # does the step, returns what it found (raises to fail)


class StepFailed(Exception):
    """A step could not do its part (the message says what was wrong)."""


class Checklist:
    def __init__(self, session, cfg, agent, out: Path, ask, yes_static: bool, yes_moving: bool):
        self.s, self.cfg, self.agent, self.out = session, cfg, agent, out
        self.ask, self.yes_static, self.yes_moving = ask, yes_static, yes_moving
        self.frame = None
        self.board_view = None  # the twin's calibration world and camera for step 3 (_board_view)
        self.observed = None
        self.decision = None
        self.plan = None

    def save(self, name: str, rgb: np.ndarray) -> str:
        from PIL import Image

        p = self.out / name
        Image.fromarray(rgb).save(p)
        return name


# ---- the steps -------------------------------------------------------------------------------------
def _camera(c: Checklist) -> str:
    from tso_app.runtime.visualize import depth_image

    c.s.camera.start()
    _board_view(c)  # the twin: step 3's board world, built while no arm is connected yet
    if getattr(c.s, "check_camera", False):
        from tso_app.cell import check_camera

        check_camera(c.s.calibration, c.s.camera)  # the camera the calibration file was made with (exit 2)
    frame = c.s.camera.capture(c.cfg.camera.timeout_s)
    c.frame = frame
    valid = frame.depth > 0
    if valid.mean() < 0.5:
        raise StepFailed(f"only {valid.mean():.0%} of the depth image has readings; check the lens and the light")
    c.save("camera_rgb.png", frame.color)
    c.save("camera_depth.png", depth_image(frame.depth))
    k = frame.intrinsics
    return (f"{k.width}x{k.height}, fx {k.fx:.1f} fy {k.fy:.1f} cx {k.cx:.1f} cy {k.cy:.1f}; depth readings "
            f"{valid.mean():.0%}, median {np.median(frame.depth[valid]):.3f} m (images camera_rgb.png, camera_depth.png)"
            + _camera_settings_line(c.s.camera))


def _camera_settings_line(camera) -> str:
    """What the camera runs with (its identity's settings), for a person picking [camera]
    color_exposure / color_gain / white_balance: the values auto-exposure reached are here."""
    identity = getattr(camera, "identity", None)
    settings = dict(getattr(identity, "settings", {}) or {})
    settings.update(settings.pop("pinned", {}) or {})
    shown = [f"{key} {settings[key]:g}" if isinstance(settings[key], float) else f"{key} {settings[key]}"
             for key in ("visual_preset", "laser_power", "color_exposure", "color_gain", "white_balance",
                         "color_white_balance") if settings.get(key) is not None]
    note = settings.get("note") or settings.get("warning")
    return (f"; camera settings: {', '.join(shown)}" if shown else "") + (f"; {note}" if note else "")


def _board_view(c: Checklist):
    """The twin's calibration world (the board lying on the table where [calibration] says) and
    a camera on it, built once, in step 1: before the arm connects, since building and the first
    render take seconds the main loop would not check in (hardware.liveness: the RTDE watchdog
    then stops the control script)."""
    if c.board_view is None and c.s.twin is not None:
        from tso_app.cell import board_spec, twin_camera, twin_offsets
        from tso_app.cell.calibration_procedure import _twin_world

        fixed = c.cfg.camera.mount == "fixed"
        world = _twin_world(c.cfg, board_spec(c.cfg), held=False, fixed_camera=fixed, offsets=twin_offsets(c.cfg))
        camera = twin_camera(c.cfg, world, "overhead" if fixed else "wrist_camera",
                             size=(c.cfg.camera.width, c.cfg.camera.height))
        camera.capture()  # the renderer's context now, not in step 3
        c.board_view = (world, camera)
    return c.board_view


def _board_frame(c: Checklist):
    """A frame with the board lying on the table where [calibration] says: the twin renders its
    calibration world with the arm where it is; on the real cell a person lays it there."""
    if c.s.twin is not None:
        world, camera = _board_view(c)
        check_in()
        if c.s.robot is not None:
            world.set_arm_joints(np.asarray(c.s.robot.joint_positions(), dtype=float))
        frame = camera.capture()
        check_in()
        return frame
    from tso_app.runtime.prompt import ask

    if not c.yes_static:
        ask("      lay the ChArUco board flat on the table where [calibration] board_center_m / board_yaw_deg say "
            "(take it away again before step 6), press Enter (q = stop) > ", "the board prompt of step 3", c.ask)
    return c.s.camera.capture(c.cfg.camera.timeout_s)


def corner_errors(observation, K: np.ndarray, dist: np.ndarray, T_camera_board: np.ndarray) -> np.ndarray:
    """Pixels between each board corner detected and where the calibration puts it."""
    import cv2

    P = observation.object_points @ T_camera_board[:3, :3].T + T_camera_board[:3, 3]
    proj, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), K, dist)
    return np.linalg.norm(proj.reshape(-1, 2) - observation.image_points, axis=1)


def _calibration(c: Checklist) -> str:
    from calibration.detection import BoardDetector, BoardNotFound
    from calibration.report import overlay_image
    from calibration.transforms import invert
    from tso_app.cell import board_spec

    cal = c.s.calibration
    T_base_camera = cal.T_base_table @ c.s.perception.camera_pose_in_table()
    spec = board_spec(c.cfg)
    frame = _board_frame(c)
    K = frame.intrinsics.matrix()
    dist = np.asarray(getattr(frame.intrinsics, "distortion", ()) or np.zeros(5), float)
    try:
        obs = BoardDetector(spec, K, dist).detect(frame.color)
    except BoardNotFound as e:
        obs = None
        why = f"{e}: is the board on the table where [calibration] says, and the arm at the observation pose?"
    T_camera_board = invert(T_base_camera) @ cal.T_base_table @ spec.T_table_board
    img = overlay_image(frame.color, K, dist, T_base_camera, cal.T_base_table, spec,
                        (np.array(c.cfg.safety.workspace_min), np.array(c.cfg.safety.workspace_max)), obs,
                        lines=[f"calibration: {cal.to_dict().get('source')}"])
    import cv2

    cv2.imwrite(str(c.out / "calibration_overlay.png"), img)
    if obs is None:
        raise StepFailed(f"{why} (overlay in calibration_overlay.png)")
    err = corner_errors(obs, K, dist, T_camera_board)
    limit = c.cfg.calibration.check_max_corner_px
    line = (f"{cal.to_dict().get('source')}; the board's {obs.n} corners are {float(np.sqrt(np.mean(err ** 2))):.2f} px "
            f"RMS, {float(err.max()):.2f} px at most, from where the calibration puts them (pass mark "
            f"{limit:g} px, [calibration] check_max_corner_px); overlay in calibration_overlay.png")
    if float(err.max()) > limit:
        raise StepFailed(line + ": the camera or the table moved since the calibration, or the board is not where "
                         "[calibration] says: calibrate again")
    return line


def _robot(c: Checklist) -> str:
    robot = c.s.robot
    robot.connect()
    st = robot.status()
    if not st.connected:
        raise StepFailed(f"not connected: {st.message}")
    table = getattr(robot, "kinematics", None)
    if table is not None:
        c.s.execution.use_kinematics(table)  # as a run's connect does: plan with the arm's own kinematics
    q = robot.joint_positions()
    kinematics = ""
    report = getattr(robot, "kinematics_report", None)
    if report:
        if report["refused"]:
            raise StepFailed(f"the app's kinematics disagree with the controller's: {robot.connect_checks}")
        kinematics = (f"; kinematics {report['nominal_at_connect_mm']:.2f} mm off the controller with the nominal "
                      f"model, {report['fitted_at_connect_mm']:.2f} mm with the fitted one ({report['source']})")
    who = getattr(robot, "identity", None)
    who = f"{who.model}, serial {who.serial or '-'}, {who.firmware}; " if who is not None else ""
    return f"connected, {st.mode.value}{(' (' + st.message + ')') if st.message else ''}; {who}joints " + \
        " ".join(f"{np.degrees(v):.1f}" for v in q) + " deg" + kinematics


def _limits(c: Checklist) -> str:
    s = c.cfg.safety
    st = c.s.robot.status()
    if not st.ok:
        raise StepFailed(f"the robot is not ready: {st.mode.value} {st.message}".strip())
    gate = c.s.execution.planner.gate.limits
    config_box = (tuple(s.workspace_min), tuple(s.workspace_max))
    if (gate.workspace_min, gate.workspace_max) != config_box or gate.table_clearance != s.table_clearance:
        raise StepFailed("the gate's limits differ from the config")
    settings = getattr(c.s.robot, "settings", None)
    joints = getattr(settings, "limits", None)
    if joints is not None and (abs(joints.max_speed - s.max_joint_speed) > 1e-9 or abs(joints.max_acc - s.max_joint_acc) > 1e-9):
        raise StepFailed("the driver's joint limits differ from the config")
    lower, upper = c.cfg.robot.joint_range
    for who, lim in (("the gate's", gate.joints), ("the driver's", joints)):
        if lim is not None and not (np.allclose(lim.lower, lower, atol=1e-9) and np.allclose(lim.upper, upper, atol=1e-9)):
            raise StepFailed(f"{who} joint range differs from [robot] joint_min_deg / joint_max_deg")
    r = c.cfg.robot
    ranges = ", ".join(f"[{a:g}, {b:g}]" for a, b in zip(r.joint_min_deg, r.joint_max_deg))
    if settings is not None and getattr(settings, "push_guard_force", s.push_guard_force) != s.push_guard_force:
        raise StepFailed("the driver's push guard differs from the config")
    found = (f"workspace {s.workspace_min}..{s.workspace_max} m (table frame), table clearance "
             f"{s.table_clearance * 1000:.0f} mm, joints <= {s.max_joint_speed_deg_s:.0f} deg/s and "
             f"{s.max_joint_acc_deg_s2:.0f} deg/s^2, contact force {s.contact_force_limit:.0f} N "
             f"(pushing {s.push_force_limit:.0f} N, a push ends at {s.push_guard_force:.0f} N), joint ranges {ranges} deg "
             f"(the pendant's Joint Limits must be the same); the driver's own checks use the same")
    if hasattr(c.s.robot, "joints_within_safety_limits") and joints is not None:
        found += "\n      " + "\n      ".join(_probe_controller_limits(c, joints, c.s.execution.planner.T_base_table, config_box))
    return found


def _probe_controller_limits(c: Checklist, joints, T_base_table: np.ndarray, box) -> list[str]:
    """What the controller's own safety limits accept: each joint at each end of its range
    (the others at the observation pose), then the workspace box's corners (the TCP pointing as
    at the observation pose). Lines to print; nothing moves."""
    from itertools import product

    from hardware.ur5e.dh import JOINT_NAMES, UR5E_DH, fk_dh
    from hardware.ur5e.pose import matrix_to_pose, pose_to_matrix

    robot = c.s.robot
    home = np.asarray(c.s.execution.home_joints, dtype=float)
    lines = ["the controller's own safety limits (isJointsWithinSafetyLimits: its joint limits, and its planes for "
             "the TCP there), each joint at an end of its range, the others at the observation pose:"]
    for j, name in enumerate(JOINT_NAMES):
        answers = []
        for end in (joints.lower[j], joints.upper[j]):
            q = home.copy()
            q[j] = end
            answers.append(f"{np.degrees(end):.1f} deg {'accepted' if robot.joints_within_safety_limits(q) else 'REFUSED'}")
        lines.append(f"  {name}: " + ", ".join(answers))
    T_tcp = fk_dh(home, getattr(robot, "kinematics", UR5E_DH)) @ pose_to_matrix(robot.settings.tcp_offset)
    lines.append("the workspace box's corners (isPoseWithinSafetyLimits, table frame m, the TCP pointing as at the "
                 "observation pose):")
    for corner in product(*zip(box[0], box[1])):
        T = T_tcp.copy()
        T[:3, 3] = (T_base_table @ np.append(corner, 1.0))[:3]
        ok = robot.pose_within_safety_limits(matrix_to_pose(T))
        lines.append(f"  ({corner[0]:+.3f}, {corner[1]:+.3f}, {corner[2]:+.3f}) {'accepted' if ok else 'REFUSED'}")
    return lines


def _home(c: Checklist) -> str:
    from tso_app.cell.session import FIRST_MOTION_SCALE

    ex = c.s.execution
    q = c.s.robot.joint_positions()
    if np.max(np.abs(q - ex.home_joints)) < np.radians(0.05):
        return "at the observation pose already"
    t0 = time.monotonic()
    ex.go_home()  # the session's first motion: planned and gated at FIRST_MOTION_SCALE
    return (f"moved to the observation pose in {time.monotonic() - t0:.1f} s at {FIRST_MOTION_SCALE:.0%} speed, "
            f"{np.degrees(np.max(np.abs(q - ex.home_joints))):.1f} deg at most on a joint")


def _pushable(d):
    """``d``, if the App would carry it out: refused (StepFailed) as the App refuses it, for
    numbers that are not finite (Decision.refusal) or a push that cannot be done (Invalid:
    out of range, off the table)."""
    from policies.push import Push

    refused = d.refusal()
    if refused:
        raise StepFailed(f"the agent's {d.primitive} is refused: {refused}")
    if not isinstance(d.push, Push):
        raise StepFailed(f"the agent chose {d.primitive}, which is invalid here: {d.push.reason}")
    return d


def _dry_push(c: Checklist) -> str:
    from tso_app.runtime.visualize import push_image

    c.observed = c.s.perception.observe()
    noise = ""
    level = c.observed.obs.table_level  # the camera's depth on the bare table (policies.table_level)
    if level is not None:
        problem = level.noise_problem()
        if problem:
            raise StepFailed(problem)
        noise = (f"; the table's depth noise {level.noise_m * 1000:.1f} mm, {level.speck_fraction:.1%} of its cells "
                 f"above the obstacle level")
    c.decision = c.agent.decide(c.observed.obs)
    d = _pushable(c.decision)
    c.plan = c.s.execution.planner.plan_push(d.push, c.s.robot.joint_positions())
    if not c.plan.ok:
        raise StepFailed(c.plan.reason)
    c.save("dry_run_push.png", push_image(c.observed.obs, d.push, f"{d.primitive} (planned, not moved)"))
    return (f"{d.primitive} {[round(float(a), 3) for a in d.action]}, planned: {c.plan.trajectory.duration:.1f} s, "
            f"IK error {c.plan.info['ik_max_position_error_m'] * 1000:.2f} mm{noise}; picture dry_run_push.png")


def _air_push(c: Checklist) -> str:
    from policies.push import Push
    from tso_app.cell import make_planner
    from tso_app.cell.session import FIRST_MOTION_SCALE

    if c.decision is None:
        raise StepFailed("no planned push (step 6 did not run)")
    push = c.decision.push
    lifted = Push(push.primitive, push.action, tuple(seg + np.array([0.0, 0.0, AIR_HEIGHT]) for seg in push.segments))
    planner = make_planner(c.cfg, c.s.execution.planner.T_base_table, FIRST_MOTION_SCALE).with_kinematics(
        tuple(c.s.execution.planner.arm.spec.dh))
    plan = planner.plan_push(lifted, c.s.robot.joint_positions())
    if not plan.ok:
        raise StepFailed(plan.reason)
    c.s.robot.execute(plan.trajectory)
    return f"the push {AIR_HEIGHT * 100:.0f} cm above the table, {plan.trajectory.duration:.1f} s at {FIRST_MOTION_SCALE:.0%} speed"


def _real_push(c: Checklist) -> str:
    c.observed = c.s.perception.observe()
    d = _pushable(c.agent.decide(c.observed.obs))
    plan = c.s.execution.plan(d.push)
    if not plan.ok:
        raise StepFailed(plan.reason)
    result = c.s.execution.execute(plan)
    return f"{d.primitive} pushed in {result['duration']:.1f} s; final joint error {result['final_joint_error_deg']:.3f} deg"


def _touch(c: Checklist) -> str:
    from tso_app.cell.session import FIRST_MOTION_SCALE
    from tso_app.cell.calibration import touch_planners
    from tso_app.runtime.touch import TouchFailed, touch_table

    robot, cal = c.s.robot, c.cfg.calibration
    if not hasattr(robot, "touch"):
        raise StepFailed("the touch-off needs the UR5e driver (its TCP force); this robot has none")
    table = tuple(c.s.execution.planner.arm.spec.dh)
    T = np.asarray(c.s.execution.planner.T_base_table, dtype=float)
    search = cal.touch_search_mm / 1000.0
    planner, touch_planner = touch_planners(c.cfg, T, FIRST_MOTION_SCALE, table)
    try:
        result = touch_table(robot, planner, touch_planner, T, home=c.s.execution.home_joints, points=cal.touch_points,
                             radius=cal.touch_radius_m, speed=cal.touch_speed_mm_s / 1000.0, force_n=cal.touch_force_n,
                             search=search, fingertip_radius=c.cfg.robot.fingertip_radius,
                             tolerance_mm=cal.touch_tolerance_mm, log=lambda text: print(text, file=sys.stderr))
    except TouchFailed as e:
        raise StepFailed(str(e)) from None
    line = (f"the touched table is {result.centre_offset_mm:+.2f} mm from the calibration's at its centre, tilted "
            f"{result.tilt_deg:.3f} deg; worst point {result.worst_mm:.2f} mm (tolerance {result.tolerance_mm:g} mm)")
    if not result.agrees:
        raise StepFailed(line + ": calibrate again, or write the touched table into the file with tso-app calibrate "
                         "--touch --write-table")
    return line


STEPS = (
    Step("camera", "the RGB image shows the table; the depth image is smooth where the table is, with no large holes",
         False, _camera),
    Step("robot", "the controller is in Remote Control; the model, serial number and PolyScope version printed are "
         "the pendant's (About), and so are the joints", False, _robot),
    Step("calibration", "the table axes sit on the table centre (x red, y green), the yellow box around the "
         "workspace, the red crosses on the board's green circles; then take the board away", False, _calibration),
    Step("limits", "the limits printed are the ones you expect for this cell; on the UR5e, what its controller "
         "accepts matches the pendant's Installation > Safety (joint limits, planes): every joint end and box corner "
         "the cell needs accepted", False, _limits),
    Step("home", "the arm moved slowly to the observation pose, camera looking straight down at the table", True, _home),
    Step("dry_run_push", "the planned push (blue arrow) starts behind the target and goes where a push should",
         False, _dry_push),
    Step("air_push", "the arm traced the push in the air, clear of the objects, and came back", True, _air_push),
    Step("real_push", "the push moved the objects as planned, and the arm came back to the observation pose",
         True, _real_push),
    Step("touch", "the fingertip came down slowly onto the bare table at each point and went back up; nothing else "
         "touched", True, _touch),
)


def run(args: argparse.Namespace, cfg: AppConfig) -> int:
    from tso_app.cell.agents import make_agent
    from tso_app.runtime.record import claim_out_dir, new_run_dir
    from tso_app.cell.session import build_session

    fake, cfg = robot_choice(args, cfg)
    yes_static, yes_moving = args.yes, args.yes and fake
    steps = [s for s in STEPS if (args.push or s.name != "real_push") and (args.touch or s.name != "touch")]
    if not sys.stdin.isatty() and not (yes_static and (yes_moving or not any(s.moves for s in steps))):
        raise BadInput("the checklist asks a person at every step, and stdin is not a terminal (on the twin, --yes "
                       "answers for you)", field="check")
    from tso_app import liveview

    liveview.check_arguments(args)
    out = claim_out_dir(Path(args.out)) if args.out else new_run_dir(cfg.run.path, "check")
    # The moving steps ask before they move, so the session's first motion (the move home) is
    # slow but needs no second confirmation.
    session = build_session(cfg, fake=fake, mode="arm", robot=args.robot, calibration=args.calibration,
                            rtde=args.rtde, confirm_first_motion=lambda what: None)
    results: list[dict] = []
    code, status, note, desc, where = 0, "running", "", None, "the start"
    checklist = None
    try:
        agent, desc = make_agent(cfg, session.spec, args.policy, args.baseline)
        session.begin_episode(cfg.episode.env, 0, 0, 1)  # the twin: a scene; the real cell: a person sets one
        checklist = Checklist(session, cfg, agent, out, None, yes_static, yes_moving)
        shown = _ShownChecklist(checklist)
        with liveview.attached(args, cfg, shown, session, name=out.name):
            for i, step in enumerate(steps, 1):
                where = f"step {i} ({step.name})"
                entry = _do(checklist, i, len(steps), step)
                results.append(entry)
                shown.after(step.name, entry["passed"])
                if not entry["passed"]:
                    code = EXIT_ATTENTION
                    break
                with hold_signals(raise_after=True):  # never cut short: a signal comes after it
                    _write_report(out, results, session, desc, status)
        status = "failed" if code else "passed"
    except OperatorStopped as e:  # the end of input or a terminal gone at a prompt: not passed
        code, status, note = EXIT_ATTENTION, "stopped", str(e)
    except KeyboardInterrupt as e:  # Ctrl-C, SIGTERM, SIGHUP: the report says so, then exit 130 / 143 / 129
        status, note = "interrupted", f"stopped by {Interrupted.of(e).name} during {where}"
        raise
    except BaseException as e:
        status, note = "error", f"{type(e).__name__}: {' '.join(str(e).split())} during {where}"
        raise
    finally:
        with hold_signals(raise_after=True):
            try:
                if session.robot is not None:
                    session.robot.stop()
            finally:
                try:
                    if desc is not None:
                        _write_report(out, results, session, desc, status, note)
                finally:
                    try:
                        session.close()
                    finally:
                        view = getattr(checklist, "board_view", None) if checklist is not None else None
                        if view is not None:
                            view[1].stop()
    passed = sum(e["passed"] for e in results)
    print(f"tso-app check: {passed}/{len(steps)} steps passed; report in {out}", file=sys.stderr if args.json else sys.stdout)
    if status == "stopped":
        print(f"tso-app check: {note}; not passed", file=sys.stderr)
    elif code:
        failed = results[-1]
        print(f"tso-app check: step {failed['step']} ({failed['name']}) failed: {failed['detail']}", file=sys.stderr)
    if args.json:
        print(dumps({"passed": passed, "steps": len(steps), "status": status, "results": results,
                     "report": str(out)}))
    return code


class _ShownChecklist:
    """What the live view (tso_app.liveview) reads of an App, fed by the checklist's steps: the
    observation, the decision and the plan of the dry-run push, and a state per step."""

    def __init__(self, checklist: Checklist):
        from types import SimpleNamespace

        self.c = checklist
        self.on_state = self.on_episode_end = None
        self.episode = SimpleNamespace(index=0, steps=0, observed=None, decision=None, plan=None)

    def after(self, name: str, passed: bool) -> None:
        from tso_app.runtime.states import Event, State

        if self.on_state is None:
            return
        ep, c = self.episode, self.c
        ep.observed, ep.decision, ep.plan = c.observed, c.decision, c.plan
        states = {"dry_run_push": (State.OBSERVE, State.DECIDE, State.PLAN), "home": (State.HOME,),
                  "air_push": (State.EXECUTE,), "real_push": (State.EXECUTE,), "robot": (State.CONNECT,)}
        for state in states.get(name, (State.CHECK,)):
            self.on_state(state, Event.OK if passed else Event.FAULT)


def _do(c: Checklist, i: int, n: int, step: Step) -> dict:
    check_in()  # the main loop is alive (hardware.liveness): a step at a time
    out = sys.stdout
    print(f"[{i}/{n}] {step.name}{' (the arm moves)' if step.moves else ''}", file=out, flush=True)
    t0 = time.monotonic()
    where = f"step {i} ({step.name})"
    if step.moves and not _ask(c, "the arm moves in this step: go?", True, where):
        return {"step": i, "name": step.name, "passed": False, "detail": "not run: the person said no", "look": step.look}
    try:
        detail = step.run(c)
    except StepFailed as e:
        return {"step": i, "name": step.name, "passed": False, "detail": str(e), "look": step.look,
                "seconds": round(time.monotonic() - t0, 2)}
    except Exception as e:  # a fault in a step fails the step; the check stops safely
        c.s.stop_robot()
        return {"step": i, "name": step.name, "passed": False, "detail": f"{type(e).__name__}: {' '.join(str(e).split())}",
                "look": step.look, "seconds": round(time.monotonic() - t0, 2)}
    print(f"      {detail}", file=out)
    print(f"      look at: {step.look}", file=out, flush=True)
    ok = _ask(c, "does it look right?", step.moves, where)
    return {"step": i, "name": step.name, "passed": ok, "detail": detail if ok else f"the person said no ({detail})",
            "look": step.look, "seconds": round(time.monotonic() - t0, 2)}


def _ask(c: Checklist, question: str, moving: bool, where: str) -> bool:
    """y: True; anything else False; the end of input or a terminal gone: OperatorStopped."""
    from tso_app.runtime.prompt import yes

    return (c.yes_moving if moving else c.yes_static) or yes(f"      {question} [y/N] > ", where, c.ask)


def _write_report(out: Path, results: list[dict], session, agent: str, status: str, note: str = "") -> None:
    """report.json: ``status`` running (steps still to come), passed, failed, stopped (the person's
    stop: the end of input or a terminal gone at a prompt), interrupted (Ctrl-C, SIGTERM,
    SIGHUP) or error; ``passed`` is true only when every step ran and passed."""
    from tso_app.runtime.record import atomic_write

    doc = {"drivers": session.description, "devices": session.devices(), "agent": agent,
           "calibration": session.calibration_record(),
           "steps": results, "status": status, "passed": status == "passed"}
    if note:
        doc["note"] = note
    atomic_write(out / "report.json", dumps(doc, indent=2, default=str).encode())
