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


# [robot] keys the UR5e driver's tool check needs that the config does not have yet. Until the
# config schema has them (payload_kg, payload_tolerance_kg, tcp_tolerance_mm,
# tcp_rotation_tolerance_deg), these values stand in; they are here, in the one place that
# maps the config, and nowhere else.
PENDING_ROBOT_KEYS = {
    "payload_kg": 0.15,  # push rod + bracket + D415 (the twin's tool mass)
    "payload_tolerance_kg": 0.05,
    "tcp_tolerance_mm": 1.0,
    "tcp_rotation_tolerance_deg": 1.0,
}


def _robot_key(cfg: AppConfig, name: str) -> float:
    return float(getattr(cfg.robot, name, PENDING_ROBOT_KEYS[name]))


def ur5e_settings(cfg: AppConfig):
    """The real UR5e driver's settings: [robot] and [safety]."""
    import math

    from hardware.ur5e.settings import UR5eSettings, push_rod_tcp

    r = cfg.robot
    return UR5eSettings(
        host=r.host, connect_timeout_s=r.connect_timeout_s, rtde_frequency_hz=r.rtde_frequency_hz,
        limits=joint_limits(cfg), start_tolerance=r.start_tolerance,
        contact_force_limit=cfg.safety.contact_force_limit, tcp_offset=push_rod_tcp(r.tool_rod_length),
        tcp_tolerance=_robot_key(cfg, "tcp_tolerance_mm") / 1000.0,
        tcp_rotation_tolerance=math.radians(_robot_key(cfg, "tcp_rotation_tolerance_deg")),
        payload_mass=_robot_key(cfg, "payload_kg"), payload_tolerance=_robot_key(cfg, "payload_tolerance_kg"),
    )


def ur_emulator_settings(cfg: AppConfig, **extra):
    """The UR controller emulator for this config: the arm-mode twin, configured with the push
    rod's TCP and payload (so the driver's tool check passes) and [safety]'s force limit;
    ``extra`` overrides any EmulatorSettings field."""
    from hardware.sim.ur_controller.settings import EmulatorSettings
    from hardware.ur5e.settings import push_rod_tcp

    values = {"force_limit": cfg.safety.contact_force_limit, "tcp_offset": push_rod_tcp(cfg.robot.tool_rod_length),
              "payload_mass": _robot_key(cfg, "payload_kg"), **extra}
    return EmulatorSettings.for_twin(twin_settings(cfg, mode="arm"), **values)
