"""OBSERVE: from the sensors to an Observation (the paper's features).

Two sources behind one method:
- CameraPerception: a Camera (RealSense or the twin's rendered D415) plus the calibration;
  used on the real cell and in the arm-mode twin.
- TopViewPerception: the twin's exact top view, rasterised from the boxes or ray cast
  (fingertip mode, training, evaluation); the paper's rendered overhead camera goes through
  CameraPerception with a fixed mount.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from hardware.errors import HardwareFault
from hardware.liveness import check_in
from hardware.types import RGBDFrame


class DepthFault(HardwareFault):
    """The depth image is mostly missing: the camera, not the scene, is at fault."""


@dataclass
class Observed:
    obs: object  # policies.features.Observation
    frame: RGBDFrame | None
    T_table_camera: np.ndarray | None
    timings_ms: dict = field(default_factory=dict)


class CameraPerception:
    def __init__(self, camera, robot, calibration, spec, mount: str, timeout_s: float, *, walls: bool,
                 depth_frames: int, max_hole_fraction: float = 0.5):
        if not (isinstance(depth_frames, int) and 1 <= depth_frames <= 15):
            raise ValueError(f"CameraPerception.depth_frames must be a whole number from 1 to 15, got {depth_frames!r}")
        self.camera = camera
        self.depth_frames = depth_frames
        self.walls = walls
        self.robot = robot
        self.calibration = calibration
        self.spec = spec
        self.grid = spec.grid()
        self.mount = mount
        self.timeout_s = timeout_s
        self.max_hole_fraction = max_hole_fraction
        self.T_table_base = np.linalg.inv(calibration.T_base_table)

    def camera_pose_in_table(self) -> np.ndarray:
        if self.mount == "wrist":
            T_base_camera = self.robot.flange_pose() @ self.calibration.T_flange_camera
        else:
            T_base_camera = self.calibration.T_base_camera
        return self.T_table_base @ T_base_camera

    def _capture(self):
        check_in()  # a frame at a time: five of them can take a second on a loaded host
        return self.camera.capture(self.timeout_s)

    def observe(self) -> Observed:
        from policies.features import observe_rgbd
        from policies.mask import TargetNotVisible

        from hardware.depth_median import median_frame

        t0 = time.perf_counter()
        # [camera] depth_frames of the still scene, merged by the per-pixel median (noise, flying pixels).
        frame = median_frame([self._capture() for _ in range(self.depth_frames)])
        t1 = time.perf_counter()
        holes = float((frame.depth <= 0).mean())
        if holes > self.max_hole_fraction:
            raise DepthFault(f"camera: {holes:.0%} of the depth image is missing "
                             f"(limit {self.max_hole_fraction:.0%}); check the lens and the lighting")
        T_table_camera = self.camera_pose_in_table()
        try:
            obs = observe_rgbd(frame, T_table_camera, self.grid, self.spec, walls=self.walls)
        except TargetNotVisible as e:
            e.frame = frame  # the look that lost the target, for the run record
            raise
        t2 = time.perf_counter()
        return Observed(obs, frame, T_table_camera, {"capture": (t1 - t0) * 1e3, "features": (t2 - t1) * 1e3})


class TopViewPerception:
    """The twin seen straight from above, without a camera ("boxes" or "raycast")."""

    def __init__(self, twin, spec, method: str):
        from policies.twin_sensing import TwinTopViewSensor

        self.sensor = TwinTopViewSensor(twin, spec, method=method)

    def observe(self) -> Observed:
        t0 = time.perf_counter()
        H, M = self.sensor.images()
        t1 = time.perf_counter()
        from policies.features import observe

        obs = observe(H, M, self.sensor.grid, self.sensor.spec, walls=self.sensor.walls)
        t2 = time.perf_counter()
        return Observed(obs, None, None, {"capture": (t1 - t0) * 1e3, "features": (t2 - t1) * 1e3})
