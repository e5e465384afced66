"""The one place where drivers are chosen, keyed by the driver names in the config.

Real drivers are imported lazily inside their builders, so the twin runs on a machine
without pyrealsense2 or ur-rtde working.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from hardware.errors import DriverUnavailable
from hardware.interfaces import Camera, Robot


@dataclass
class Drivers:
    camera: Camera
    robot: Robot
    twin: object | None = None  # hardware.sim.twin.Twin when the twin is used


@dataclass
class DriverOptions:
    camera: dict = field(default_factory=dict)  # width, height, serial, timeout_s, camera name...
    robot: dict = field(default_factory=dict)  # host, connect_timeout_s, force_limit...
    camera_faults: dict = field(default_factory=dict)  # twin only (tests)
    robot_faults: dict = field(default_factory=dict)  # twin only (tests)


def _twin_camera(opts: DriverOptions, twin) -> Camera:
    from hardware.sim.camera import TwinCamera

    o = opts.camera
    return TwinCamera(twin, o.get("name", "wrist_camera"), o.get("width", 1280), o.get("height", 720),
                      depth_noise=o.get("depth_noise", 0.0), faults=opts.camera_faults)


def _twin_robot(opts: DriverOptions, twin) -> Robot:
    from hardware.sim.robot import TwinRobot

    o = opts.robot
    return TwinRobot(twin, force_limit=o.get("force_limit", 12.0), settle_time=o.get("settle_time", 0.3),
                     faults=opts.robot_faults)


def _not_built(name: str) -> Callable:
    def build(opts: DriverOptions, twin):
        raise DriverUnavailable(f"driver {name!r} is not built yet; use the twin (driver = \"twin\", or --fake)")

    return build


CAMERA_DRIVERS: dict[str, Callable] = {"twin": _twin_camera, "realsense": _not_built("realsense")}
ROBOT_DRIVERS: dict[str, Callable] = {"twin": _twin_robot, "ur5e": _not_built("ur5e")}


def make_drivers(robot_driver: str, camera_driver: str, opts: DriverOptions, twin=None) -> Drivers:
    """Build the camera and robot named in the config. The twin drivers need `twin`."""
    if robot_driver not in ROBOT_DRIVERS:
        raise DriverUnavailable(f"unknown robot driver {robot_driver!r}; choose one of {', '.join(ROBOT_DRIVERS)}")
    if camera_driver not in CAMERA_DRIVERS:
        raise DriverUnavailable(f"unknown camera driver {camera_driver!r}; choose one of {', '.join(CAMERA_DRIVERS)}")
    if "twin" in (robot_driver, camera_driver) and twin is None:
        raise DriverUnavailable("the twin drivers need a twin cell (hardware.sim.twin.Twin)")
    return Drivers(CAMERA_DRIVERS[camera_driver](opts, twin), ROBOT_DRIVERS[robot_driver](opts, twin), twin)
