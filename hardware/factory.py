"""The one place where drivers are chosen: a registry of camera and robot drivers keyed by the
driver names of the config (``[camera] driver``, ``[robot] driver``).

Each entry names its typed settings class (one per driver, built from the config by the app
in ``tso_app.cell``; no driver keeps defaults of its own) and a builder. Real drivers are
imported lazily inside their builders, so the twin runs on a machine where pyrealsense2 or
ur-rtde cannot load. A twin camera needs a twin world to look at; it does not care which
robot driver moves the arm (the UR controller emulator runs the twin arm in another process
and feeds the camera's world from there).

To add a driver: write its settings class and its driver in ``hardware/<device>/``, and add
one ``DriverEntry`` below.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from hardware.errors import DriverUnavailable
from hardware.interfaces import Camera, Robot


@dataclass(frozen=True)
class DriverEntry:
    """A driver in the registry: ``module:Class`` of its settings and of the driver itself.

    ``needs_twin``: the driver looks at (or moves) a twin world, passed as its first argument.
    """

    name: str
    settings: str
    driver: str
    needs_twin: bool
    description: str

    def settings_class(self) -> type:
        return _load(self.settings)

    def driver_class(self) -> type:
        return _load(self.driver)


def _load(path: str) -> Any:
    module, _, attr = path.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except ImportError as e:  # a driver's library missing or broken on this machine
        raise DriverUnavailable(f"cannot load {path} ({type(e).__name__}: {e})") from None


CAMERAS: dict[str, DriverEntry] = {
    e.name: e for e in (
        DriverEntry("twin", "hardware.sim.camera:TwinCameraSettings", "hardware.sim.camera:TwinCamera", True,
                    "the MuJoCo twin's rendered camera"),
        DriverEntry("realsense", "hardware.realsense.settings:RealSenseSettings",
                    "hardware.realsense.driver:RealSenseCamera", False, "Intel RealSense D415 over pyrealsense2"),
    )
}
ROBOTS: dict[str, DriverEntry] = {
    e.name: e for e in (
        DriverEntry("twin", "hardware.sim.robot:TwinRobotSettings", "hardware.sim.robot:TwinRobot", True,
                    "the MuJoCo twin's UR5e"),
        DriverEntry("ur5e", "hardware.ur5e.settings:UR5eSettings", "hardware.ur5e.driver:UR5eRobot", False,
                    "Universal Robots UR5e over ur-rtde"),
    )
}


def _entry(registry: dict[str, DriverEntry], kind: str, name: str) -> DriverEntry:
    try:
        return registry[name]
    except KeyError:
        raise DriverUnavailable(f"unknown {kind} driver {name!r}; choose one of {', '.join(registry)}") from None


def camera_entry(name: str) -> DriverEntry:
    return _entry(CAMERAS, "camera", name)


def robot_entry(name: str) -> DriverEntry:
    return _entry(ROBOTS, "robot", name)


def _build(entry: DriverEntry, kind: str, settings: Any, twin: Any, faults: dict | None) -> Any:
    cls = entry.settings_class()
    if not isinstance(settings, cls):
        raise TypeError(f"{kind} driver {entry.name!r} takes {cls.__name__}, got {type(settings).__name__}")
    driver = entry.driver_class()
    if entry.needs_twin:
        if twin is None:
            raise DriverUnavailable(f"the {kind} driver {entry.name!r} needs a twin world to work on")
        return driver(twin, settings, faults=faults)
    if faults:
        raise DriverUnavailable(f"fault drills are for the twin; the {kind} driver {entry.name!r} takes none")
    return driver(settings)


def make_camera(name: str, settings: Any, *, twin: Any = None, faults: dict | None = None) -> Camera:
    """The camera driver registered under ``name``, built with its settings object."""
    return _build(camera_entry(name), "camera", settings, twin, faults)


def make_robot(name: str, settings: Any, *, twin: Any = None, faults: dict | None = None) -> Robot:
    """The robot driver registered under ``name``, built with its settings object."""
    return _build(robot_entry(name), "robot", settings, twin, faults)
