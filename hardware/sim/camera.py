"""TwinCamera: RGB-D frames of the twin rendered offscreen, with a D415's size and intrinsics.

MuJoCo renders with square pixels and the principal point at the image centre, from a
vertical field of view; the reported intrinsics are the ones actually rendered (fx = fy from
fovy, cx = (W-1)/2, cy = (H-1)/2 in OpenCV's pixel-centre convention).

On a randomised twin (its ``draw``, hardware.sim.randomize) a frame is what a D415 would give:
the colour image with the episode's channel gains and noise, the depth through the D415 noise
model (hardware.sim.depth_noise) at the episode's scale, and the intrinsics it reports off the
rendered ones by the episode's focal and principal-point errors. The noise of the k-th frame
of an episode depends on the episode's draw and k only.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import mujoco
import numpy as np

from hardware.errors import CameraTimeout, HardwareFault
from hardware.sim.depth_noise import DepthNoise
from hardware.types import Intrinsics, RGBDFrame

# MuJoCo camera frame (x right, y up, looking along -z) -> OpenCV (x right, y down, z forward).
_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])


def camera_pose(model: mujoco.MjModel, data: mujoco.MjData, cam_id: int) -> np.ndarray:
    """T_world_camera in the OpenCV convention."""
    T = np.eye(4)
    T[:3, :3] = data.cam_xmat[cam_id].reshape(3, 3) @ _MJ_TO_CV
    T[:3, 3] = data.cam_xpos[cam_id]
    return T


def rendered_intrinsics(model: mujoco.MjModel, cam_id: int, width: int, height: int) -> Intrinsics:
    fovy = np.deg2rad(model.cam_fovy[cam_id])
    f = (height / 2) / np.tan(fovy / 2)
    return Intrinsics(width, height, f, f, (width - 1) / 2, (height - 1) / 2)


@dataclass(frozen=True, kw_only=True)
class TwinCameraSettings:
    """Everything the twin camera's driver needs; built from the config in one place
    (tso_app.cell). ``camera``: the MJCF camera ("wrist_camera", "overhead", "cell_view").
    Depth outside [depth_min, depth_max] m reads 0 (no reading), as on a D415.
    ``depth_noise``: standard deviation of Gaussian depth noise, m (0: exact).
    ``color_noise``: standard deviation of Gaussian noise on each colour channel, grey levels
    (0: exact; a real sensor's image noise, for checks of what reads the image)."""

    camera: str
    width: int
    height: int
    depth_min: float
    depth_max: float
    depth_noise: float
    show_robot: bool = False  # people's views of the cell only; the app's cameras never do
    color_noise: float = 0.0

    def __post_init__(self) -> None:
        if not (0 < self.width <= 4096 and 0 < self.height <= 4096):
            raise ValueError(f"TwinCameraSettings: image size {self.width}x{self.height} out of range")
        for name in ("depth_min", "depth_max", "depth_noise", "color_noise"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"TwinCameraSettings.{name} must be finite and >= 0, got {v!r}")
        if self.depth_max <= self.depth_min:
            raise ValueError("TwinCameraSettings: depth_max must be above depth_min")


class TwinCamera:
    """Implements hardware.Camera on a TwinWorld (the world may be swapped between episodes).

    `faults` lets tests exercise the app's fault handling with a real camera object:
    {"timeout_after": n} raises CameraTimeout from the (n+1)-th capture on;
    {"hole_fraction": f} blanks that fraction of depth readings; {"hide_target": True}
    paints the target like an obstacle.
    """

    def __init__(self, source, settings: TwinCameraSettings, seed: int = 0, faults: dict | None = None):
        # `source` is a TwinWorld or anything with a `.world` (a Twin whose world is rebuilt
        # for every scene); the camera follows the current world.
        self._source = source
        self.settings = settings
        self.camera = settings.camera
        self.width, self.height = settings.width, settings.height
        self.depth_noise = settings.depth_noise
        self.show_robot = settings.show_robot
        self.faults = dict(faults or {})
        self._rng = np.random.default_rng(seed)
        self._renderer: mujoco.Renderer | None = None
        self._model_id = None
        self.captures = 0
        self._draw = self._draw_rng = None  # the episode whose noise stream _draw_rng is

    @property
    def world(self):
        return getattr(self._source, "world", self._source)

    @property
    def identity(self):
        """The twin's camera as a device: rendered by MuJoCo, with the settings it renders
        with (a D415 reports its own; ``hardware.realsense.driver.read_settings``)."""
        from hardware.types import DeviceIdentity

        s = self.settings
        return DeviceIdentity("camera", "D415 twin (MuJoCo render)", f"twin:{self.camera}", f"MuJoCo {mujoco.__version__}",
                              {"width": s.width, "height": s.height, "depth_min_m": s.depth_min, "depth_max_m": s.depth_max,
                               "depth_noise_m": s.depth_noise, "color_noise": s.color_noise, "source": "twin"})

    def start(self) -> None:
        """Opens the renderer once the twin holds a scene (the first capture does otherwise)."""
        if getattr(self._source, "scene", True) is not None:
            self._ensure_renderer()

    def _ensure_renderer(self) -> None:
        m = self.world.model
        if self._renderer is not None and self._model_id == id(m):
            return
        self.stop()
        cam_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, self.camera)
        if cam_id < 0:
            names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(m.ncam)]
            raise HardwareFault(f"twin camera {self.camera!r} not in the model; cameras: {', '.join(names)}")
        try:
            self._renderer = mujoco.Renderer(m, self.height, self.width)
        except Exception as e:  # GL context creation failures come as various types
            raise HardwareFault(
                f"twin camera: no OpenGL backend could start ({type(e).__name__}: {e}); "
                "set MUJOCO_GL=egl (or osmesa) and install libegl1/libosmesa6"
            ) from None
        self._cam_id = cam_id
        self._model_id = id(m)
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False
        self._opt = mujoco.MjvOption()
        # Scene objects and the table only: the tool is out of the real camera's view when it
        # observes, so the twin does not render the robot's group either (unless asked).
        self._opt.geomgroup[:] = [1, 1, 1, int(self.show_robot), 0, 0]
        self._opt.sitegroup[:] = 0  # sites are markers for code, not things a camera sees

    @property
    def draw(self):
        """The randomised twin's episode draw (None: a plain twin, exact frames)."""
        return getattr(self._source, "draw", None)

    @property
    def intrinsics(self) -> Intrinsics:
        """What the camera reports: the rendered intrinsics, or on a randomised twin those off
        by the episode's calibration errors."""
        self._ensure_renderer()
        K = rendered_intrinsics(self.world.model, self._cam_id, self.width, self.height)
        d = self.draw
        if d is None:
            return K
        dx, dy = d.principal_point_offset
        return Intrinsics(K.width, K.height, K.fx * d.focal_scale, K.fy * d.focal_scale, K.cx + dx, K.cy + dy)

    def capture(self, timeout_s: float = 2.0) -> RGBDFrame:
        self._ensure_renderer()
        limit = self.faults.get("timeout_after")
        if limit is not None and self.captures >= limit:
            raise CameraTimeout(f"twin camera: no frame within {timeout_s:.1f} s (injected fault)")
        self.captures += 1
        m, d, r = self.world.model, self.world.data, self._renderer
        saved_rgba = None
        if self.faults.get("hide_target"):
            g = self.world.target_geom
            saved_rgba = m.geom_rgba[g].copy()
            m.geom_rgba[g] = (0.2, 0.4, 0.85, 1.0)
        r.update_scene(d, camera=self._cam_id, scene_option=self._opt)
        color = r.render().copy()
        r.enable_depth_rendering()
        r.update_scene(d, camera=self._cam_id, scene_option=self._opt)
        depth = r.render().astype(np.float32)
        r.disable_depth_rendering()
        if saved_rgba is not None:
            m.geom_rgba[self.world.target_geom] = saved_rgba
        depth[depth >= m.vis.map.zfar * m.stat.extent * 0.99] = 0.0
        if self.draw is not None:
            color, depth = self._as_d415(color, depth)
        if self.settings.color_noise > 0:
            noisy = color + self._rng.normal(0, self.settings.color_noise, color.shape)
            color = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        if self.depth_noise > 0:
            depth = depth + self._rng.normal(0, self.depth_noise, depth.shape).astype(np.float32) * (depth > 0)
        depth[(depth < self.settings.depth_min) | (depth > self.settings.depth_max)] = 0.0
        hole = float(self.faults.get("hole_fraction", 0.0))
        if hole > 0:
            depth[self._rng.random(depth.shape) < hole] = 0.0
        T = camera_pose(m, d, self._cam_id)
        return RGBDFrame(color, depth, self.intrinsics, time.time(), T)

    def _as_d415(self, color: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The randomised episode's sensor: D415 depth noise (from the true colours, whose dark
        surfaces read badly), then the colour image's channel gains and noise."""
        d = self.draw
        if d is not self._draw:  # a new episode: its own noise stream
            self._draw, self._draw_rng = d, np.random.default_rng([d.seed, d.noise_seed])
        rng = self._draw_rng
        fx = rendered_intrinsics(self.world.model, self._cam_id, self.width, self.height).fx
        depth = DepthNoise(d.depth_noise_scale).apply(depth, color, fx, rng)
        if d.color_gain != (1.0, 1.0, 1.0) or d.color_noise > 0:
            c = color.astype(np.float32) * np.asarray(d.color_gain, np.float32)
            if d.color_noise > 0:
                c += rng.normal(0.0, d.color_noise, c.shape).astype(np.float32)
            color = np.clip(np.rint(c), 0, 255).astype(np.uint8)
        return color, depth

    def stop(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
            self._model_id = None
