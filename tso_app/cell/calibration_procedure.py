"""The robot side of ``tso-app calibrate``: where the calibration cell comes from (the twin,
built for calibrating; or the real drivers) and how the robot visits the poses.

Every generated pose goes the way a push does: IK of the fingertip site (``IkSolver``) for the
flange pose that puts the camera (or the held board) where the view wants it, then
``Planner.plan_joint_move`` from the measured joints, which runs the safety gate. A pose whose
IK misses or whose move the gate refuses is skipped (and said so); the next one is tried.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from calibration.board import BoardSpec
from calibration.poses import T_V_board, calibration_views, eye_in_hand_targets, eye_to_hand_targets
from calibration.solve import Capture
from calibration.transforms import homogeneous, invert
from hardware.liveness import check_in
from tso_app.config import AppConfig

# Where the twin's held board sits on the flange (its view frame V: centre of the board, z
# toward the fixed camera): 20 cm to the flange's +y, facing away from the tool (up while the
# tool points down), clear of the wrist and the rod. Also the nominal mount the generated
# fixed-camera poses are planned with (the solve does not use it: it finds T_flange_board).
T_FLANGE_HELD_V = homogeneous(np.diag([1.0, -1.0, -1.0]), (0.0, 0.20, 0.01))
# The held board sits this far from the fixed camera in the reference view.
FIXED_VIEW_DISTANCE = 0.42
TWIN_MSAA = 4  # offscreen multisamples of calibration renders


class _Holder:
    """What the twin's drivers look at (``.world``); swapped for the board-on-table world."""

    def __init__(self, world):
        self.world = world


@dataclass
class CalibrationCell:
    """The drivers and what the procedure needs to know about them. ``truth``: the twin's
    true {"T_mount", "T_base_table"} (None on the real cell)."""

    mount: str
    camera: object
    robot: object
    serial: str
    intrinsics: object
    distortion: np.ndarray
    nominal_T_mount: np.ndarray  # T_flange_camera (wrist) / T_base_camera (fixed), nominal
    is_twin: bool
    truth: dict | None = None
    place_board_on_table: Callable[[], None] | None = None  # fixed mount: the table capture's setup
    teleport: Callable[[np.ndarray], None] | None = None  # twin only: a person moving the arm
    notes: list[str] = field(default_factory=list)


def nominal_fixed_camera(cfg: AppConfig) -> np.ndarray:
    """The nominal fixed camera: the twin's overhead camera, 0.75 m above the nominal table's
    centre looking straight down (the config has no fixed-camera pose of its own yet)."""
    T_table_cam = homogeneous(np.diag([1.0, -1.0, -1.0]), (0.0, 0.0, 0.75))
    return cfg.table.T_base_table @ T_table_cam


def _board_texture(spec: BoardSpec, T_parent_board: np.ndarray, thickness: float):
    from calibration.board import texture_image
    from hardware.sim.calibration_board import BoardTexture

    img, margin = texture_image(spec)
    w, h = spec.size
    return BoardTexture(img, (w + 2 * margin, h + 2 * margin),
                        T_parent_board @ homogeneous(np.eye(3), (-margin, -margin, 0.0)), thickness)


def _twin_world(cfg: AppConfig, spec: BoardSpec, *, held: bool, fixed_camera: bool, offsets):
    """A calibration world: the board held by the flange or lying on the table; for a fixed
    camera, a D415 where the paper's overhead camera is (the [camera] intrinsics), its true
    pose off the nominal by the mount offset."""
    from hardware.sim.scene import SceneSpec
    from hardware.sim.twin import Twin
    from hardware.sim.world import TwinWorld
    from hardware.ur5e.model import fovy_from_intrinsics
    from tso_app.cell import twin_settings

    twin = Twin(twin_settings(cfg, "arm"))  # the true table and wrist camera mount
    thickness = cfg.calibration.board_thickness_m
    opts = dataclasses.replace(twin.world_options(), offsamples=TWIN_MSAA, overhead_camera=True,
                               offscreen_size=(max(cfg.camera.width, 1280), max(cfg.camera.height, 720)))
    if fixed_camera:
        opts = dataclasses.replace(opts, overhead_offset=offsets.T_mount,
                                   paper_camera_fovy_deg=fovy_from_intrinsics(cfg.camera.height, cfg.camera.fy))
    if held:
        opts = dataclasses.replace(opts, held_board=_board_texture(spec, T_FLANGE_HELD_V @ T_V_board(spec), thickness))
    else:
        opts = dataclasses.replace(opts, calibration_board=_board_texture(spec, spec.T_table_board, thickness))
    return TwinWorld(SceneSpec("calibration", 0, []), twin.settings.cell, opts)


def twin_cell(cfg: AppConfig, mount: str, spec: BoardSpec, *, depth_noise: float, color_noise: float = 0.0,
              seed: int = 0, offsets=None) -> CalibrationCell:
    """The twin built for calibrating: an empty table with the board on it (wrist) or held by
    the flange in front of the fixed camera (fixed), anti-aliased renders, depth noise."""
    from hardware.factory import make_robot
    from hardware.sim.camera import TwinCamera, camera_pose
    from hardware.ur5e.model import T_flange_camera
    from tso_app.cell import arm_spec, true_T_base_table, twin_camera_settings, twin_offsets, twin_robot_settings

    offsets = offsets or twin_offsets(cfg)
    fixed = mount == "fixed"
    holder = _Holder(_twin_world(cfg, spec, held=fixed, fixed_camera=fixed, offsets=offsets))
    name = "wrist_camera" if mount == "wrist" else "overhead"
    settings = dataclasses.replace(twin_camera_settings(cfg, name, size=(cfg.camera.width, cfg.camera.height)),
                                   depth_noise=depth_noise, color_noise=color_noise)
    camera = TwinCamera(holder, settings, seed=seed)  # built here for the noise seed
    robot = make_robot("twin", twin_robot_settings(cfg), twin=holder)
    T_base_table = true_T_base_table(cfg, offsets)
    if mount == "wrist":
        from tso_app.cell import true_arm_spec

        truth = {"T_mount": T_flange_camera(true_arm_spec(cfg, offsets)), "T_base_table": T_base_table}
        nominal = T_flange_camera(arm_spec(cfg))
    else:
        import mujoco

        m = holder.world.model
        cam_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "overhead")
        truth = {"T_mount": camera_pose(m, holder.world.data, cam_id), "T_base_table": T_base_table}
        nominal = nominal_fixed_camera(cfg)

    def place_board_on_table() -> None:
        q = holder.world.data.qpos[holder.world.model.jnt_qposadr[holder.world.arm_joint_ids()]].copy()
        holder.world = _twin_world(cfg, spec, held=False, fixed_camera=True, offsets=offsets)
        holder.world.set_arm_joints(q)

    def teleport(q: np.ndarray) -> None:
        holder.world.set_arm_joints(q)

    camera.start()
    return CalibrationCell(mount, camera, robot, f"twin:{name}", camera.intrinsics, np.zeros(5), nominal, True, truth,
                           place_board_on_table if mount == "fixed" else None, teleport)


def real_cell(cfg: AppConfig, mount: str) -> CalibrationCell:
    """The real UR5e + D415 from the config's drivers: the robot connected first (a missing
    robot is reported as such), then the camera, whose own intrinsics and distortion the
    calibration uses."""
    from hardware.factory import make_camera, make_robot
    from hardware.ur5e.model import T_flange_camera
    from tso_app import cell

    driver = cell.real_robot_driver(cfg)
    cell.check_real_arm_camera(cfg, driver, cfg.camera.driver)
    robot = make_robot(driver, cell.robot_settings(cfg, driver))
    camera = make_camera(cfg.camera.driver, cell.camera_settings(cfg, cfg.camera.driver))
    robot.connect()
    try:
        camera.start()
        frame = camera.capture(cfg.camera.timeout_s)
    except BaseException:
        robot.disconnect()
        raise
    k = frame.intrinsics
    nominal = T_flange_camera(cell.arm_spec(cfg)) if mount == "wrist" else nominal_fixed_camera(cfg)
    serial = getattr(getattr(camera, "device", None), "serial", "") or cfg.camera.serial
    return CalibrationCell(mount, camera, robot, serial, k, np.asarray(k.distortion or np.zeros(5), float), nominal, False)


# --------------------------------------------------------------------------- poses


def target_flange_poses(cfg: AppConfig, cell: CalibrationCell, spec: BoardSpec, planner, n: int, seed: int = 0,
                        q_home: np.ndarray | None = None) -> list[np.ndarray]:
    """Candidate flange poses (more than ``n``: some will be skipped), nominal geometry only.

    Wrist: views around the board on the (nominal) table, the reference view at the distance
    the observation pose sees the board from; it is the observation pose itself, so the
    generated list starts with the first tilted view. Fixed: the held board in front of the
    nominal fixed camera."""
    count = 3 * n + 6
    if cell.mount == "wrist":
        T_base_V = cfg.table.T_base_table @ spec.T_table_board @ invert(T_V_board(spec))
        q_home = cfg.robot.home_joints if q_home is None else q_home
        T_base_cam_home = planner.arm.flange_pose(q_home) @ cell.nominal_T_mount
        distance = float(np.linalg.norm(T_base_cam_home[:3, 3] - T_base_V[:3, 3]))
        views = calibration_views(count + 1, distance, seed=seed)[1:]
        return eye_in_hand_targets(views, T_base_V, cell.nominal_T_mount)
    views = calibration_views(count, FIXED_VIEW_DISTANCE, seed=seed)
    return eye_to_hand_targets(views, cell.nominal_T_mount, T_FLANGE_HELD_V)


def visit_generated(cell: CalibrationCell, planner, targets: list[np.ndarray], want: int, q_home: np.ndarray,
                    motion, timeout_s: float, log=print, capture_home: bool = True) -> tuple[list[Capture], list[str]]:
    """Move through ``targets`` (planned and gated), capturing at each, until ``want``
    captures. With ``capture_home``, the observation pose (``q_home``) is the first capture.
    Returns (captures, what was skipped and why). Ends back at ``q_home``."""
    from hardware.errors import HardwareFault
    from hardware.ur5e.model import T_flange_fingertip
    robot, camera = cell.robot, cell.camera
    ik = planner.ik
    T_ff = T_flange_fingertip(planner.arm.spec)
    captures: list[Capture] = []
    skipped: list[str] = []

    def skip(text: str) -> None:
        skipped.append(text)
        log(f"  skipped {text}")

    def move_to(q_goal: np.ndarray, what: str) -> bool:
        plan = planner.plan_joint_move(robot.joint_positions(), q_goal)
        if not plan.ok:
            skip(f"{what}: {plan.reason}")
            return False
        robot.execute(plan.trajectory)
        return True

    if not move_to(q_home, "observation pose"):
        raise HardwareFault(f"cannot reach the observation pose: {skipped[-1]}")
    if capture_home:
        captures.append(Capture(robot.flange_pose(), camera.capture(timeout_s), "observation"))
        log(f"  pose {len(captures) - 1:2d}: observation pose")
    for k, T_flange in enumerate(targets):
        check_in()  # the main loop is alive (hardware.liveness): a view at a time
        if len(captures) >= want:
            break
        r = ik.solve(T_flange @ T_ff, q_home, q_posture=q_home, position_tolerance=motion.ik_position_tolerance,
                     orientation_tolerance_deg=motion.ik_orientation_tolerance_deg)
        if not r.ok:
            skip(f"view {k}: out of reach (IK {r.position_error * 1000:.1f} mm / {r.orientation_error_deg:.2f} deg)")
            continue
        if not move_to(r.q, f"view {k}"):
            continue
        captures.append(Capture(robot.flange_pose(), camera.capture(timeout_s), f"view {k}"))
        log(f"  pose {len(captures) - 1:2d}: view {k}")
    move_to(q_home, "the way back to the observation pose")
    return captures, skipped


def visit_manual(cell: CalibrationCell, want: int, ask: Callable[[str], str], log=print,
                 simulated: list[np.ndarray] | None = None) -> list[Capture]:
    """A person moves the arm (freedrive / teach mode) and presses Enter at each pose; 'q'
    ends early. On the twin, ``simulated`` joint vectors stand in for the person's moves. The end
    of input or a terminal gone stops the calibration (tso_app.errors.OperatorStopped)."""
    from tso_app.runtime.prompt import ask as ask_operator

    captures: list[Capture] = []
    for k in range(want):
        answer = ask_operator(f"pose {k + 1}/{want}: move the arm so the camera sees the whole board from another "
                              "angle (turn the wrist too), hold still, press Enter (q: done) ",
                              f"pose {k + 1}/{want}", ask, stop=())
        if answer == "q":
            break
        if simulated is not None:
            if k >= len(simulated):
                break
            cell.teleport(simulated[k])
        captures.append(Capture(cell.robot.flange_pose(), cell.camera.capture(), f"manual {k}"))
        log(f"  pose {k:2d}: captured")
    return captures


def simulated_manual_joints(planner, targets: list[np.ndarray], want: int, q_home: np.ndarray, motion,
                            include_home: bool = True) -> list[np.ndarray]:
    """Joint vectors a person might have moved the twin to: the observation pose (with
    ``include_home``), then IK solutions of the targets."""
    from hardware.ur5e.model import T_flange_fingertip
    ik = planner.ik
    T_ff = T_flange_fingertip(planner.arm.spec)
    out = [np.asarray(q_home, float)] if include_home else []
    for T in targets:
        if len(out) >= want:
            break
        r = ik.solve(T @ T_ff, q_home, q_posture=q_home, position_tolerance=motion.ik_position_tolerance,
                     orientation_tolerance_deg=motion.ik_orientation_tolerance_deg)
        if r.ok:
            out.append(r.q)
    return out


def stdin_ask(prompt: str) -> str:
    """A prompt on stderr, the answer from stdin; EOFError at the end of input (tso_app.runtime.prompt)."""
    from tso_app.runtime.prompt import stderr_input

    return stderr_input(prompt)
