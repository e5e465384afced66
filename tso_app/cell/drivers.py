"""The settings of each driver kind, one registered function per driver name (``ROBOT_SETTINGS``,
``CAMERA_SETTINGS``), checked at import against ``hardware.factory``'s registry: the one list
of driver names, which the config's allowed values (``tso_app.config.schema``) and the CLI's
choices (``real_robot_drivers``) also come from.

Adding a driver: its folder under ``hardware/``, one ``DriverEntry`` in ``hardware.factory``,
one function here registered under its name (``@robot_settings_for("name")``), and its
config keys.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from hardware.factory import CAMERAS, ROBOTS, camera_entry, robot_entry
from tso_app.cell.basics import joint_limits, twin_camera_settings
from tso_app.cell.twin import twin_settings
from tso_app.config import AppConfig

__all__ = [
    "ROBOT_SETTINGS", "CAMERA_SETTINGS", "robot_settings_for", "camera_settings_for",
    "real_robot_drivers", "real_robot_driver", "robot_settings", "check_real_arm_camera",
    "camera_settings", "twin_camera", "realsense_settings", "twin_robot_settings", "ur5e_settings",
    "ur_emulator_settings"
]

ROBOT_SETTINGS: dict[str, Callable[..., Any]] = {}  # driver name -> f(cfg) -> its settings object
CAMERA_SETTINGS: dict[str, Callable[..., Any]] = {}  # driver name -> f(cfg, playback_file=, record_file=)


def robot_settings_for(name: str):
    def register(fn):
        ROBOT_SETTINGS[name] = fn
        return fn
    return register


def camera_settings_for(name: str):
    def register(fn):
        CAMERA_SETTINGS[name] = fn
        return fn
    return register


def real_robot_drivers() -> tuple[str, ...]:
    """The robot drivers that move a real arm (no twin world): ``--robot``'s choices."""
    return tuple(name for name, entry in ROBOTS.items() if not entry.needs_twin)


def real_robot_driver(cfg: AppConfig) -> str:
    """The driver of the real arm: [robot] driver when it moves one, else the first that does
    (``--robot`` without a name, ``calibrate`` and ``home`` on the real cell)."""
    return cfg.robot.driver if cfg.robot.driver in real_robot_drivers() else real_robot_drivers()[0]


def robot_settings(cfg: AppConfig, driver: str):
    """The settings object of the robot driver registered as ``driver``."""
    robot_entry(driver).settings_class()  # an unknown or unloadable driver: one line, exit 2
    return ROBOT_SETTINGS[driver](cfg)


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
    camera_entry(driver).settings_class()
    return CAMERA_SETTINGS[driver](cfg, playback_file=playback_file, record_file=record_file or "")


def twin_camera(cfg: AppConfig, world, camera: str = "wrist_camera", size: tuple[int, int] | None = None):
    """A twin camera on ``world`` (the twin, or a world of its that it can render: a
    calibration's), built through ``hardware.factory`` as every driver is: [camera]'s wrist
    D415, or another MJCF camera of the twin (``twin_camera_settings``)."""
    from hardware.factory import make_camera

    return make_camera("twin", twin_camera_settings(cfg, camera, size), twin=world)


@camera_settings_for("twin")
def _twin_wrist_or_overhead(cfg: AppConfig, *, playback_file: str = "", record_file: str = ""):
    """The wrist D415, or the twin's fixed overhead camera for a fixed mount (the twin neither
    plays nor records a file)."""
    return twin_camera_settings(cfg, "wrist_camera" if cfg.camera.mount == "wrist" else "overhead")


@camera_settings_for("realsense")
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


@robot_settings_for("twin")
def twin_robot_settings(cfg: AppConfig):
    from hardware.sim.robot import TwinRobotSettings

    return TwinRobotSettings(force_limit=cfg.safety.contact_force_limit, push_force_limit=cfg.safety.push_force_limit,
                             push_guard_force=cfg.safety.push_guard_force,
                             settle_time=cfg.sim.settle_time,
                             limits=joint_limits(cfg), start_tolerance=cfg.robot.start_tolerance)


@robot_settings_for("ur5e")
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


def _check_registry() -> None:
    """Every driver of hardware.factory has its settings function here, and no other."""
    for kind, registry, ours in (("robot", ROBOTS, ROBOT_SETTINGS), ("camera", CAMERAS, CAMERA_SETTINGS)):
        if set(registry) != set(ours):
            raise ImportError(f"tso_app.cell.drivers: the {kind} drivers of hardware.factory ({', '.join(registry)}) "
                              f"and their settings functions here ({', '.join(ours)}) differ")


_check_registry()
