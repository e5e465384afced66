"""The cell's shared pieces, read by every assembler: the feature spec, the joint limits, the
planner, the arm and cell specs (nominal, and the twin's true ones with [sim]'s offsets), the
board, and the twin's true calibrations. The bottom file of ``tso_app.cell``: it imports no
other file of the wing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from tso_app.config import AppConfig

__all__ = [
    "feature_spec", "cell_walls", "joint_limits", "twin_camera_settings", "planning_settings",
    "make_planner", "arm_spec", "cell_spec", "TwinOffsets", "twin_offsets", "true_arm_spec",
    "true_T_base_table", "true_cell_spec", "board_spec", "TrueCalibration", "twin_calibration",
    "overhead_calibration"
]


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
