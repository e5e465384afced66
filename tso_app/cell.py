"""Everything the app builds from its config: the twin, the drivers, the feature spec.

This is where config sections become the plain settings objects of hardware/ and policies/,
so those packages never see the app's config schema.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from tso_app.config import AppConfig


def feature_spec(cfg: AppConfig):
    """[features], with the table size, the episode's distances and the fingertip."""
    from policies.features import FeatureSpec

    return FeatureSpec.from_mapping({
        "features": cfg.features.model_dump(),
        "episode": cfg.episode.model_dump(),
        "table": cfg.table.model_dump(),
        "robot": cfg.robot.model_dump(),
    })


def cell_walls(cfg: AppConfig, env: str | None = None) -> bool:
    """Whether the cell has walls on the table edges: [table] walls, or a twin scene
    generator that needs them (Env-3)."""
    from hardware.sim.scenes import WALLED_ENVS

    return cfg.table.walls or (env or cfg.episode.env) in WALLED_ENVS


def joint_limits(cfg: AppConfig):
    """What a trajectory may ask of the arm: [robot]'s joint range and [safety]'s speeds."""
    from hardware.types import JointLimits

    s = cfg.safety
    lower, upper = cfg.robot.joint_range
    return JointLimits(lower=tuple(lower), upper=tuple(upper), max_speed=s.max_joint_speed,
                       max_acc=s.max_joint_acc, max_step=s.max_joint_step)


def twin_camera_settings(cfg: AppConfig, camera: str = "wrist_camera", size: tuple[int, int] | None = None,
                         show_robot: bool = False):
    """The twin camera: the wrist D415 at [camera]'s size, or another MJCF camera of the twin
    ("overhead": the paper's 640x480; "cell_view": a picture of the cell for people)."""
    from hardware.sim.camera import TwinCameraSettings

    if size is None:
        size = {"overhead": (640, 480), "cell_view": (960, 720)}.get(camera, (cfg.camera.width, cfg.camera.height))
    return TwinCameraSettings(camera=camera, width=size[0], height=size[1], depth_min=cfg.camera.depth_min,
                              depth_max=cfg.camera.depth_max, depth_noise=0.0, show_robot=show_robot)


def robot_settings(cfg: AppConfig, driver: str):
    """The settings object of the robot driver registered as ``driver``."""
    from hardware.factory import robot_entry

    robot_entry(driver).settings_class()  # an unknown or unloadable driver: one line, exit 2
    return {"twin": twin_robot_settings, "ur5e": ur5e_settings}[driver](cfg)


def check_real_arm_camera(cfg: AppConfig, robot_driver: str, camera_driver: str, field: str = "[camera] driver"):
    """A real arm needs a real camera: the UR5e driver with the twin's camera would push, again
    and again, on a simulated image that never changes. BadInput (exit 2) naming the setting.
    (The UR controller emulator, ``run --fake --rtde``, moves the twin's arm and may use it.)"""
    from tso_app.errors import BadInput

    if robot_driver == "ur5e" and camera_driver == "twin":
        raise BadInput("the real UR5e needs a real camera: the twin's camera never sees the real table; use "
                       "realsense (or run --fake --rtde for the emulated arm with the twin's camera)",
                       file=cfg.origin("camera", "driver") if field == "[camera] driver" else None, field=field,
                       value=camera_driver)


def camera_settings(cfg: AppConfig, driver: str, *, playback_file: str = "", record_file: str | None = None):
    """The settings object of the camera driver registered as ``driver`` (a D415 playing a
    recording, or recording the run, with ``playback_file`` / ``record_file``)."""
    from hardware.factory import camera_entry

    camera_entry(driver).settings_class()
    if driver == "twin":  # the wrist D415, or the twin's fixed overhead camera for a fixed mount
        return twin_camera_settings(cfg, "wrist_camera" if cfg.camera.mount == "wrist" else "overhead")
    return realsense_settings(cfg, playback_file=playback_file, record_file=record_file or "")


def realsense_settings(cfg: AppConfig, *, playback_file: str = "", record_file: str = ""):
    """The D415 driver's settings from [camera]. ``playback_file``: play a recording instead of
    the live camera (``replay``); ``record_file``: record the live run (``run --record-camera``)."""
    from hardware.realsense.settings import RealSenseSettings

    c = cfg.camera
    return RealSenseSettings(serial=c.serial, width=c.width, height=c.height, fps=c.fps, depth_width=c.depth_width,
                             depth_height=c.depth_height, depth_min=c.depth_min, depth_max=c.depth_max,
                             timeout_s=c.timeout_s, warmup_frames=c.warmup_frames, filters=tuple(c.filters),
                             fx=c.fx, fy=c.fy, cx=c.cx, cy=c.cy, intrinsics_tolerance=c.intrinsics_tolerance_px,
                             intrinsics_source=c.intrinsics, preset=str(cfg.resolve_path(c.preset)) if
                             c.preset.lower().endswith(".json") else c.preset, laser_power=c.laser_power,
                             color_exposure=c.color_exposure, color_gain=c.color_gain, white_balance=c.white_balance,
                             playback_file=playback_file, record_file=record_file)


def twin_robot_settings(cfg: AppConfig):
    from hardware.sim.robot import TwinRobotSettings

    return TwinRobotSettings(force_limit=cfg.safety.contact_force_limit, push_force_limit=cfg.safety.push_force_limit,
                             push_guard_force=cfg.safety.push_guard_force,
                             settle_time=cfg.sim.settle_time,
                             limits=joint_limits(cfg), start_tolerance=cfg.robot.start_tolerance)


def planning_settings(cfg: AppConfig):
    """[motion] and [safety] as the planner and the gate read them."""
    from tso_app.motion.settings import MotionLimits, PlanningSettings, SafetyLimits

    m, s = cfg.motion, cfg.safety
    return PlanningSettings(
        motion=MotionLimits(push_speed=m.push_speed, transfer_speed=m.transfer_speed,
                            approach_height=m.approach_height, waypoint_spacing=m.waypoint_spacing,
                            ik_position_tolerance=m.ik_position_tolerance,
                            ik_orientation_tolerance=m.ik_orientation_tolerance, tool_yaw=m.tool_yaw),
        safety=SafetyLimits(workspace_min=s.workspace_min, workspace_max=s.workspace_max,
                            table_clearance=s.table_clearance, joints=joint_limits(cfg)),
    )


def make_planner(cfg: AppConfig, T_base_table: np.ndarray | None = None, speed_scale: float = 1.0):
    """The planner for this cell: the UR5e with the configured tool, on the table pose the
    app believes in (the calibration's, or the config's nominal one). ``speed_scale`` (0, 1]
    plans slower: joint speeds and accelerations, and the tool's speeds, scaled by it."""
    import dataclasses

    from tso_app.motion import ArmModel, Planner

    if not 0.0 < speed_scale <= 1.0:
        raise ValueError(f"speed_scale must be in (0, 1], got {speed_scale}")
    T = cfg.table.T_base_table if T_base_table is None else T_base_table
    settings = planning_settings(cfg)
    if speed_scale != 1.0:
        m, s = settings.motion, settings.safety
        settings = dataclasses.replace(
            settings,
            motion=dataclasses.replace(m, push_speed=m.push_speed * speed_scale,
                                       transfer_speed=m.transfer_speed * speed_scale),
            safety=dataclasses.replace(s, joints=dataclasses.replace(
                s.joints, max_speed=s.joints.max_speed * speed_scale, max_acc=s.joints.max_acc * speed_scale)))
    joints = settings.safety.joints
    return Planner(ArmModel(arm_spec(cfg), (joints.lower, joints.upper)), T, settings)


def arm_spec(cfg: AppConfig):
    """The nominal arm + tool + wrist camera: what the app plans with."""
    from hardware.ur5e.model import ArmSpec, fovy_from_intrinsics

    return ArmSpec(
        rod_length=cfg.robot.tool_rod_length,
        fingertip_radius=cfg.robot.fingertip_radius,
        camera_fovy_deg=fovy_from_intrinsics(cfg.camera.height, cfg.camera.fy),
    )


def cell_spec(cfg: AppConfig, env: str | None = None):
    """The nominal cell (table pose from [table]), walled for ``env`` if it needs walls."""
    from hardware.sim.cell import CellSpec

    return CellSpec(T_base_table=cfg.table.T_base_table, size_x=cfg.table.size_x, size_y=cfg.table.size_y,
                    walls=cell_walls(cfg, env))


# --- the twin's true camera mount and table (calibration against known truth) -------------


class TwinOffsets(NamedTuple):
    """[sim] mount_offset_* / table_offset_*: the twin's true poses are nominal @ offset."""

    mount_xyz: tuple[float, float, float]
    mount_rpy: tuple[float, float, float]  # rad
    table_xyz: tuple[float, float, float]
    table_yaw: float  # rad

    @property
    def T_mount(self) -> np.ndarray:
        """T_nominal-camera_true-camera."""
        from hardware.ur5e.model import offset_transform

        return offset_transform(self.mount_xyz, self.mount_rpy)

    @property
    def T_table(self) -> np.ndarray:
        """T_nominal-table_true-table."""
        from hardware.ur5e.model import offset_transform

        return offset_transform(self.table_xyz, (0.0, 0.0, self.table_yaw))


def twin_offsets(cfg: AppConfig, *, mount_xyz=None, mount_rpy_deg=None, table_xyz=None,
                 table_yaw_deg=None) -> TwinOffsets:
    """The offsets from [sim]; any argument given wins."""
    sim = cfg.sim
    mxyz = sim.mount_offset_xyz_m if mount_xyz is None else mount_xyz
    mrpy = sim.mount_offset_rpy_deg if mount_rpy_deg is None else mount_rpy_deg
    txyz = sim.table_offset_xyz_m if table_xyz is None else table_xyz
    tyaw = float(sim.table_yaw_deg if table_yaw_deg is None else table_yaw_deg)
    return TwinOffsets(tuple(float(v) for v in mxyz), tuple(float(np.radians(v)) for v in mrpy),
                       tuple(float(v) for v in txyz), float(np.radians(tyaw)))


def true_arm_spec(cfg: AppConfig, offsets: TwinOffsets | None = None):
    """The twin's arm: the nominal one with its wrist camera moved by the mount offset, and
    its kinematics the nominal DH table plus [sim] dh_delta_* (the emulated arm's calibration)."""
    import dataclasses

    from hardware.ur5e.dh import calibrated_table

    o = offsets or twin_offsets(cfg)
    return dataclasses.replace(arm_spec(cfg), mount_offset_xyz=o.mount_xyz, mount_offset_rpy=o.mount_rpy,
                               dh=calibrated_table(cfg.sim.dh_deltas))


def true_T_base_table(cfg: AppConfig, offsets: TwinOffsets | None = None) -> np.ndarray:
    """The twin's table: the nominal [table] pose moved by the table offset."""
    return cfg.table.T_base_table @ (offsets or twin_offsets(cfg)).T_table


def true_cell_spec(cfg: AppConfig, offsets: TwinOffsets | None = None, env: str | None = None):
    """The twin's cell: the nominal one with the table moved by the table offset."""
    from hardware.sim.cell import CellSpec

    return CellSpec(T_base_table=true_T_base_table(cfg, offsets), size_x=cfg.table.size_x,
                    size_y=cfg.table.size_y, walls=cell_walls(cfg, env))


def board_spec(cfg: AppConfig):
    """The ChArUco board of [calibration], lying where the config says on the table."""
    from calibration.board import BoardSpec, board_on_table

    c = cfg.calibration
    sx, sy = c.board_squares
    T = board_on_table(sx, sy, c.board_square_m, c.board_center_m, c.board_yaw, c.board_thickness_m)
    return BoardSpec(sx, sy, c.board_square_m, c.board_marker_m, c.board_dictionary, T, c.board_legacy_pattern)


def calibration_from_file(cfg: AppConfig, path=None, *, intrinsics=None, device: bool = False):
    """The calibration file ([calibration] file, or ``path``) loaded and checked against this
    config's table, camera and mount: a ``calibration.file.LoadedCalibration`` (transforms,
    sha256, path). A file the app must not use raises BadInput (exit 2) naming the file and
    the field. ``intrinsics``: the camera's own, when a driver reports them (default: [camera]);
    ``device``: the camera's are not known yet (a D415 with [camera] intrinsics = "device"):
    ``check_camera`` compares them once it streams."""
    from calibration.file import CalibrationError, load_calibration
    from tso_app.errors import BadInput

    if path is None:
        if cfg.calibration.path is None:
            raise BadInput("no calibration file set", file=cfg.origin("calibration", "file"), field="[calibration] file")
        path = cfg.resolve_path(cfg.calibration.path)
    try:
        return load_calibration(path, nominal_T_base_table=cfg.table.T_base_table,
                                camera_intrinsics=None if device else (intrinsics or cfg.camera.config_intrinsics),
                                mount=cfg.camera.mount, pass_mark=cfg.calibration.pass_mark())
    except CalibrationError as e:
        raise BadInput(e.problem, file=e.file, field=e.field) from None


def uses_device_intrinsics(cfg: AppConfig, camera_driver: str) -> bool:
    """A real D415 (or a recording of one) with [camera] intrinsics = "device": its own
    intrinsics are used, and the calibration is checked against it once it streams."""
    return camera_driver == "realsense" and cfg.camera.intrinsics == "device"


def check_camera(calibration, camera) -> None:
    """BadInput (exit 2, one line naming both serials, or both resolutions) when ``camera``,
    streaming, is not the one the calibration file was made with. Nothing to compare for a
    calibration that is not a file, or a camera that reports neither."""
    from calibration.file import LoadedCalibration, camera_problem
    from tso_app.errors import BadInput

    intrinsics = getattr(camera, "intrinsics", None)
    if not isinstance(calibration, LoadedCalibration) or intrinsics is None:
        return
    device = getattr(camera, "device", None)
    problem = camera_problem(calibration, intrinsics, getattr(device, "serial", "") or "")
    if problem is not None:
        raise BadInput(problem.problem, file=problem.file, field=problem.field)


# --randomize: the plain twin, or one of the config's randomisation profiles.
RANDOMIZE = ("none", "train", "eval")


def randomization(cfg: AppConfig, profile="none"):
    """[randomize_<profile>] as hardware.sim.randomize.RandomizationRanges (SI units, radians),
    or None for "none" (the plain twin). A RandomizationRanges is taken as it is (a sweep's
    point, tso_app.sweep)."""
    from hardware.sim.randomize import RandomizationRanges
    from tso_app.config import RANDOMIZE_KEYS

    if isinstance(profile, RandomizationRanges):
        return profile
    if profile not in RANDOMIZE:
        raise ValueError(f"unknown randomisation {profile!r}; choose one of {', '.join(RANDOMIZE)}")
    if profile == "none":
        return None
    section = getattr(cfg, f"randomize_{profile}")
    ranges = {field: tuple(float(v) * unit for v in getattr(section, key)) for key, (field, unit) in RANDOMIZE_KEYS.items()}
    return RandomizationRanges(name=profile, shapes=tuple(section.shapes), **ranges)


def twin_settings(cfg: AppConfig, mode: str | None = None, env: str | None = None, randomize="none"):
    """The twin for ``env``'s scenes in ``mode``; ``randomize``: "none" (the plain twin) or the
    profile each episode draws from ("train", "eval", or ranges: ``randomization``)."""
    from hardware.sim.scenes import GeneratorSettings
    from hardware.sim.twin import TwinSettings

    mode = mode or cfg.sim.mode
    return TwinSettings(
        cell=true_cell_spec(cfg, env=env),  # the twin is the truth: nominal unless [sim] sets offsets
        mode=mode,
        # Fingertip mode has its own step; scenes are generated at [sim] scene_timestep in either
        # mode, so a seed gives the same scene to both.
        timestep=cfg.sim.fingertip_timestep if mode == "fingertip" else cfg.sim.timestep,
        fingertip_radius=cfg.robot.fingertip_radius,
        arm_spec=true_arm_spec(cfg) if mode == "arm" else None,
        home_joints=cfg.robot.home_joints,
        overhead_camera=cfg.sim.overhead_camera,
        offscreen_size=(max(cfg.camera.width, 960), max(cfg.camera.height, 720)),
        generator=GeneratorSettings(
            timestep=cfg.sim.scene_timestep,
            hug_probability=cfg.sim.hug_probability,
            min_target_pixels=cfg.features.min_target_pixels,
            finger_radius=cfg.robot.fingertip_radius,
            d_sing=cfg.episode.d_sing,
        ),
        randomization=randomization(cfg, randomize),
    )


# The config key behind each GeneratorSettings field that can refuse a scene (twin_settings
# above sets them), and what a refusal by it means: a setting that refuses every scene is the
# person's input, not a bug.
GENERATOR_KEYS = {"min_target_pixels": ("features", "min_target_pixels", "the target never shows that many pixels"),
                  "d_sing": ("episode", "d_sing", "the target is already singulated at that distance")}


def scene_generation_input(cfg: AppConfig, error) -> "BadInput | None":
    """The one-line BadInput (exit 2) for a hardware.sim.scenes.SceneGenerationError whose
    refusals point at a config setting, naming it; None when the draws' physics refused them."""
    from tso_app.errors import BadInput

    if error.setting not in GENERATOR_KEYS:
        return None
    section, name, why = GENERATOR_KEYS[error.setting]
    value = getattr(getattr(cfg, section), name)
    return BadInput(f"no {error.env} scene can be drawn for seed {error.seed} with it ({why}: {error.refused} of "
                    f"{len(error.reasons)} attempts refused, the last: {error.reasons[-1]}); choose a value the "
                    f"twin's scenes can meet", file=cfg.origin(section, name), field=f"[{section}] {name}",
                    value=f"{value:g}" if isinstance(value, float) else str(value))


def episode_settings(cfg: AppConfig, env: str | None = None, randomize="none"):
    """A training episode (policies.training.env.EpisodeSettings) as the app's config has it.
    A randomised twin is observed through the paper's overhead camera (rendered, with the D415
    noise), as fingertip-mode evaluation observes it; the plain twin through its exact top view."""
    from policies.training.env import EpisodeSettings

    camera = pose = None
    if randomization(cfg, randomize) is not None:
        c = overhead_calibration(cfg)
        camera = twin_camera_settings(cfg, "overhead")
        pose = tuple(float(v) for v in (np.linalg.inv(c.T_base_table) @ c.T_base_camera).ravel())
    return EpisodeSettings(env=env or cfg.episode.env, max_steps=cfg.episode.max_steps,
                           settle_time=cfg.sim.settle_time, push_speed=cfg.motion.push_speed,
                           force_limit=cfg.safety.contact_force_limit, workspace_min=cfg.safety.workspace_min,
                           workspace_max=cfg.safety.workspace_max, camera=camera, camera_pose=pose)


def make_twin(cfg: AppConfig, mode: str | None = None, env: str | None = None, randomize="none"):
    """The twin cell for ``env``'s scenes (walled for Env-3) in ``mode``, plain or randomised.
    Its arm is moved by the twin driver, which has no controller whose kinematics the app
    could fit: [sim] dh_delta_* (an arm calibration) need the UR controller emulator (--rtde)."""
    from hardware.sim.twin import Twin
    from tso_app.errors import BadInput

    if (mode or cfg.sim.mode) == "arm" and not cfg.sim.dh_deltas.is_zero:
        raise BadInput("the twin driver moves the nominal arm only: an arm calibration ([sim] dh_delta_*) needs the "
                       "UR controller emulator (run --fake --rtde), whose forward kinematics the app fits at connect; "
                       "set them to zeros here", file=cfg.origin("sim", "dh_delta_a_m"), field="[sim] dh_delta_*")
    return Twin(twin_settings(cfg, mode, env, randomize))


@dataclass(frozen=True)
class TrueCalibration:
    """Where the camera and the table are. In the twin these are the model's true values;
    on the real cell they come from the calibration file (tso-app calibrate)."""

    T_base_table: np.ndarray
    T_flange_camera: np.ndarray | None  # eye-in-hand
    T_base_camera: np.ndarray | None  # fixed camera
    source: str

    def to_dict(self) -> dict:
        return {
            "source": self.source,
            "T_base_table": self.T_base_table.tolist(),
            "T_flange_camera": None if self.T_flange_camera is None else self.T_flange_camera.tolist(),
            "T_base_camera": None if self.T_base_camera is None else self.T_base_camera.tolist(),
        }


def twin_calibration(cfg: AppConfig) -> TrueCalibration:
    """The twin's true table and wrist camera (the nominal ones unless [sim] sets offsets)."""
    from hardware.ur5e.model import T_flange_camera

    return TrueCalibration(true_T_base_table(cfg), T_flange_camera(true_arm_spec(cfg)), None, "twin ground truth")


def overhead_calibration(cfg: AppConfig) -> TrueCalibration:
    """The paper's fixed overhead camera in the twin: 0.75 m above the table centre, looking
    straight down with image up = table +y (OpenCV axes: x = +x, y = -y, z = -z)."""
    T_table_cam = np.eye(4)
    T_table_cam[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T_table_cam[2, 3] = 0.75
    T = true_T_base_table(cfg)  # the camera is fixed to the twin's table
    return TrueCalibration(T, None, T @ T_table_cam, "twin ground truth (overhead)")


def ur5e_settings(cfg: AppConfig, host: str | None = None):
    """The real UR5e driver's settings: [robot] and [safety] (``host`` instead of [robot] host)."""
    import math

    from hardware.ur5e.settings import UR5eSettings, push_rod_tcp

    r = cfg.robot
    return UR5eSettings(
        host=host or r.host, connect_timeout_s=r.connect_timeout_s, rtde_frequency_hz=r.rtde_frequency_hz,
        limits=joint_limits(cfg), start_tolerance=r.start_tolerance,
        contact_force_limit=cfg.safety.contact_force_limit, push_force_limit=cfg.safety.push_force_limit,
        push_guard_force=cfg.safety.push_guard_force, tcp_offset=push_rod_tcp(r.tool_rod_length),
        tcp_tolerance=r.tcp_tolerance_mm / 1000.0, tcp_rotation_tolerance=math.radians(r.tcp_rotation_tolerance_deg),
        payload_mass=r.payload_kg, payload_tolerance=r.payload_tolerance_kg, payload_cog=tuple(r.payload_cog_m),
        payload_cog_tolerance=r.payload_cog_tolerance_mm / 1000.0, watchdog_hz=r.watchdog_hz,
        kinematics_tolerance=r.kinematics_tolerance_mm / 1000.0, kinematics_dir=cfg.resolve_path(r.kinematics_folder),
    )


def ur_emulator_settings(cfg: AppConfig, env: str | None = None, **extra):
    """The UR controller emulator for this config: the arm-mode twin (walled for ``env`` if it
    needs walls), configured with the push rod's TCP and payload (so the driver's tool check
    passes), [safety]'s force limit and [sim]'s emulator_* pendant settings (speed slider, joint
    limits, the safety plane parallel to the table); ``extra`` overrides any EmulatorSettings field."""
    from hardware.sim.ur_controller.settings import EmulatorSettings
    from hardware.ur5e.settings import push_rod_tcp

    sim = cfg.sim
    T = np.asarray(cfg.table.T_base_table, dtype=float)
    normal = T[:3, 2]  # the table's up, in the base frame
    plane = (*(float(x) for x in normal), float(normal @ (T[:3, 3] + normal * sim.emulator_safety_plane_z_m)))
    values = {"force_limit": cfg.safety.contact_force_limit, "tcp_offset": push_rod_tcp(cfg.robot.tool_rod_length),
              "payload_mass": cfg.robot.payload_kg, "payload_cog": tuple(cfg.robot.payload_cog_m),
              "speed_slider": sim.emulator_speed_slider,
              "safety_joint_min": tuple(float(v) for v in np.radians(sim.emulator_joint_min_deg)),
              "safety_joint_max": tuple(float(v) for v in np.radians(sim.emulator_joint_max_deg)),
              "safety_plane": plane, **extra}
    return EmulatorSettings.for_twin(twin_settings(cfg, mode="arm", env=env), **values)
