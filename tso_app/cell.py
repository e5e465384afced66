"""Everything the app builds from its config: the twin, the drivers, the feature spec.

This is where config sections become the plain settings objects of hardware/ and policies/,
so those packages never see the app's config schema.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tso_app.config import AppConfig


def feature_spec(cfg: AppConfig, env: str | None = None):
    from policies.features import FeatureSpec

    episode = cfg.episode.model_dump()
    if env is not None:
        episode["env"] = env
    return FeatureSpec.from_mapping({
        "features": cfg.features.model_dump(),
        "episode": episode,
        "table": cfg.table.model_dump(),
        "robot": cfg.robot.model_dump(),
    })


def joint_limits(cfg: AppConfig):
    """What a trajectory may ask of the arm: the UR5e's joint range and [safety]'s speeds."""
    from hardware.types import JointLimits
    from hardware.ur5e.dh import JOINT_LOWER, JOINT_UPPER

    s = cfg.safety
    return JointLimits(lower=tuple(JOINT_LOWER), upper=tuple(JOINT_UPPER), max_speed=s.max_joint_speed,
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


# [camera] keys the RealSense driver needs that the config does not have yet, with the values
# to give them there (a D415 at full resolution). Until the schema has them, these stand in;
# once it does, the config's values win and this table can go.
REALSENSE_KEYS_NOT_IN_CONFIG_YET: dict[str, object] = {
    "fps": 30,
    "depth_width": 1280,
    "depth_height": 720,
    "warmup_frames": 30,  # 1 s at 30 fps for auto-exposure to settle
    "filters": (),  # any of "spatial", "temporal", "hole_filling"
    "intrinsics_tolerance": 15.0,  # px; a D415's colour fx differs by a few % unit to unit
    "playback_file": "",
    "record_file": "",
}


def realsense_settings(cfg: AppConfig, **override):
    """The D415 driver's settings from [camera]; ``override`` replaces single fields (tests,
    ``replay`` naming its recording)."""
    from hardware.realsense.settings import RealSenseSettings

    c = cfg.camera
    extra = {k: getattr(c, k, v) for k, v in REALSENSE_KEYS_NOT_IN_CONFIG_YET.items()}
    extra["filters"] = tuple(extra["filters"])
    values = dict(serial=c.serial, width=c.width, height=c.height, depth_min=c.depth_min, depth_max=c.depth_max,
                  timeout_s=c.timeout_s, fx=c.fx, fy=c.fy, cx=c.cx, cy=c.cy, **extra)
    values.update(override)
    return RealSenseSettings(**values)


def twin_robot_settings(cfg: AppConfig):
    from hardware.sim.robot import TwinRobotSettings

    return TwinRobotSettings(force_limit=cfg.safety.contact_force_limit, settle_time=cfg.sim.settle_time,
                             limits=joint_limits(cfg), start_tolerance=cfg.robot.start_tolerance)


def arm_spec(cfg: AppConfig):
    from hardware.ur5e.model import ArmSpec, fovy_from_intrinsics

    return ArmSpec(
        rod_length=cfg.robot.tool_rod_length,
        fingertip_radius=cfg.robot.fingertip_radius,
        camera_fovy_deg=fovy_from_intrinsics(cfg.camera.height, cfg.camera.fy),
    )


def cell_spec(cfg: AppConfig):
    from hardware.sim.cell import CellSpec

    return CellSpec(cfg.table.T_base_table, cfg.table.size_x, cfg.table.size_y)


def twin_settings(cfg: AppConfig, mode: str | None = None):
    from hardware.sim.scenes import GeneratorSettings
    from hardware.sim.twin import TwinSettings

    mode = mode or cfg.sim.mode
    return TwinSettings(
        cell=cell_spec(cfg),
        mode=mode,
        timestep=cfg.sim.timestep,
        fingertip_radius=cfg.robot.fingertip_radius,
        arm_spec=arm_spec(cfg) if mode == "arm" else None,
        home_joints=cfg.robot.home_joints,
        overhead_camera=cfg.sim.overhead_camera,
        offscreen_size=(max(cfg.camera.width, 960), max(cfg.camera.height, 720)),
        generator=GeneratorSettings(
            timestep=cfg.sim.timestep,
            hug_probability=cfg.sim.hug_probability,
            min_target_pixels=cfg.features.min_target_pixels,
            finger_radius=cfg.robot.fingertip_radius,
            d_sing=cfg.episode.d_sing,
        ),
    )


def make_twin(cfg: AppConfig, mode: str | None = None):
    from hardware.sim.twin import Twin

    return Twin(twin_settings(cfg, mode))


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
    from hardware.ur5e.model import T_flange_camera

    return TrueCalibration(cfg.table.T_base_table, T_flange_camera(arm_spec(cfg)), None, "twin ground truth")


def overhead_calibration(cfg: AppConfig) -> TrueCalibration:
    """The paper's fixed overhead camera in the twin: 0.75 m above the table centre, looking
    straight down with image up = table +y (OpenCV axes: x = +x, y = -y, z = -z)."""
    T_table_cam = np.eye(4)
    T_table_cam[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T_table_cam[2, 3] = 0.75
    return TrueCalibration(cfg.table.T_base_table, None, cfg.table.T_base_table @ T_table_cam, "twin ground truth (overhead)")
