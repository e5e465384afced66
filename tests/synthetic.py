"""Synthetic scenes whose answer is known, for the feature and primitive tests.

Two ways to get an observation of a list of boxes on a 0.5 x 0.5 m table:

* ``render_rgbd(boxes, camera)``: a tiny MuJoCo scene (table slab, boxes, optional walls)
  rendered with mujoco.Renderer (shadows, reflections and specular light off) into an
  RGBDFrame plus the camera pose in the table frame (OpenCV axes);
* ``rasterize(boxes, grid)``: the exact heightmap H and target mask M on a TableGrid, as a
  ray-casting twin would hand them over.

The table frame is MuJoCo's world frame here: origin at the centre of the table surface, z up.
Run ``python -m tests.synthetic`` for the timing benchmark (MUJOCO_GL=egl).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hardware.types import Intrinsics, RGBDFrame

TARGET_RGBA = (0.9, 0.1, 0.1, 1.0)
OBSTACLE_RGBAS = (
    (0.1, 0.3, 0.9, 1.0),  # blue
    (0.1, 0.7, 0.2, 1.0),  # green
    (0.9, 0.8, 0.1, 1.0),  # yellow
    (0.1, 0.7, 0.8, 1.0),  # cyan
    (0.5, 0.2, 0.8, 1.0),  # violet
    (0.85, 0.85, 0.85, 1.0),  # white
)
TABLE_RGBA = (0.55, 0.55, 0.52, 1.0)
TABLE_HALF = 0.25


@dataclass(frozen=True)
class Box:
    xy: tuple[float, float]
    half: tuple[float, float, float]  # half extents (hx, hy, hz); it rests on the table
    yaw: float = 0.0
    rgba: tuple[float, float, float, float] = TARGET_RGBA

    @property
    def is_target(self) -> bool:
        return tuple(self.rgba) == TARGET_RGBA

    @property
    def height(self) -> float:
        return 2.0 * self.half[2]

    def corners(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        hx, hy = self.half[0], self.half[1]
        local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
        R = np.array([[c, -s], [s, c]])
        return local @ R.T + np.asarray(self.xy)

    def contains(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx, dy = X - self.xy[0], Y - self.xy[1]
        lx, ly = c * dx + s * dy, -s * dx + c * dy
        return (np.abs(lx) <= self.half[0]) & (np.abs(ly) <= self.half[1])


def obstacle(xy, half, yaw=0.0, k: int = 0) -> Box:
    return Box(tuple(xy), tuple(half), yaw, OBSTACLE_RGBAS[k % len(OBSTACLE_RGBAS)])


@dataclass(frozen=True)
class CameraSpec:
    pos: tuple[float, float, float] = (0.0, 0.0, 0.66)
    lookat: tuple[float, float, float] | None = None  # None: straight down
    width: int = 640
    height: int = 480
    fovy_deg: float = 45.0

    def rotation(self) -> np.ndarray:
        """Rotation table <- camera, OpenCV axes (x right, y down, z forward); image up ~ +y."""
        pos = np.asarray(self.pos, float)
        look = np.asarray(self.lookat if self.lookat is not None else (pos[0], pos[1], 0.0), float)
        f = look - pos
        f /= np.linalg.norm(f)
        up = np.array([0.0, 1.0, 0.0])
        x = np.cross(f, up)
        if np.linalg.norm(x) < 1e-6:
            x = np.array([1.0, 0.0, 0.0])
        x /= np.linalg.norm(x)
        y_down = np.cross(f, x)
        return np.column_stack([x, y_down, f])

    def T_table_camera(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.rotation()
        T[:3, 3] = self.pos
        return T

    def intrinsics(self) -> Intrinsics:
        fy = 0.5 * self.height / math.tan(math.radians(self.fovy_deg) / 2)
        return Intrinsics(self.width, self.height, fy, fy, (self.width - 1) / 2, (self.height - 1) / 2)


def _fmt(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


def scene_xml(boxes, camera: CameraSpec, walls: bool = False) -> str:
    R = camera.rotation()
    x_mj, y_mj = R[:, 0], -R[:, 1]  # MuJoCo camera: x right, y up, looks along -z
    colours = {tuple(TABLE_RGBA): "m_table", (0.2, 0.2, 0.2, 1.0): "m_floor"}
    for b in boxes:
        colours.setdefault(tuple(b.rgba), f"m{len(colours)}")
    mats = "\n".join(
        f'    <material name="{n}" rgba="{_fmt(c)}" specular="0" shininess="0" reflectance="0"/>'
        for c, n in colours.items()
    )
    geoms = []
    for i, b in enumerate(boxes):
        geoms.append(
            f'    <geom name="b{i}" type="box" size="{_fmt(b.half)}" pos="{_fmt((*b.xy, b.half[2]))}" '
            f'euler="0 0 {b.yaw:.9g}" material="{colours[tuple(b.rgba)]}"/>'
        )
    if walls:
        for j, (p, s) in enumerate([((0.26, 0), (0.01, 0.27)), ((-0.26, 0), (0.01, 0.27)),
                                    ((0, 0.26), (0.27, 0.01)), ((0, -0.26), (0.27, 0.01))]):
            geoms.append(f'    <geom name="wall{j}" type="box" size="{_fmt((*s, 0.03))}" pos="{_fmt((*p, 0.03))}" material="m_table"/>')
    w, h = max(camera.width, 640), max(camera.height, 480)
    return f"""<mujoco model="synthetic">
  <compiler angle="radian"/>
  <visual>
    <global offwidth="{w}" offheight="{h}"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.4 0.4 0.4" specular="0 0 0"/>
    <quality shadowsize="0"/>
    <map znear="0.01" zfar="5"/>
  </visual>
  <asset>
{mats}
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 0.1" pos="0 0 -0.75" material="m_floor"/>
    <geom name="table" type="box" size="{TABLE_HALF} {TABLE_HALF} 0.02" pos="0 0 -0.02" material="m_table"/>
{chr(10).join(geoms)}
    <camera name="cam" pos="{_fmt(camera.pos)}" xyaxes="{_fmt(x_mj)} {_fmt(y_mj)}" fovy="{camera.fovy_deg}"/>
  </worldbody>
</mujoco>
"""


def render_rgbd(boxes, camera: CameraSpec = CameraSpec(), walls: bool = False) -> tuple[RGBDFrame, np.ndarray]:
    """(RGBDFrame, T_table_camera) of the boxes seen by ``camera``."""
    import mujoco

    model = mujoco.MjModel.from_xml_string(scene_xml(boxes, camera, walls))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    renderer = mujoco.Renderer(model, camera.height, camera.width)
    try:
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                     mujoco.mjtRndFlag.mjRND_SKYBOX, mujoco.mjtRndFlag.mjRND_FOG):
            renderer.scene.flags[flag] = False
        renderer.update_scene(data, "cam")
        color = renderer.render().copy()
        renderer.enable_depth_rendering()
        renderer.update_scene(data, "cam")
        depth = renderer.render().astype(np.float32)
    finally:
        renderer.close()
    frame = RGBDFrame(color=color, depth=depth, intrinsics=camera.intrinsics(), timestamp=0.0)
    return frame, camera.T_table_camera()


def rasterize(boxes, grid) -> tuple[np.ndarray, np.ndarray]:
    """Exact (H float32, M bool) of the boxes on ``grid`` (cell centres), table cells only."""
    X, Y = grid.cell_centres()
    H = np.zeros(grid.shape, np.float32)
    M = np.zeros(grid.shape, bool)
    for b in boxes:
        inside = b.contains(X, Y)
        H[inside] = np.maximum(H[inside], b.height)
        if b.is_target:
            M |= inside
    table = grid.table_mask()
    H[~table] = 0
    M &= table
    return H, M


# -- random clutter ---------------------------------------------------------------------------
def _overlap(a: Box, b: Box, gap: float) -> bool:
    """Separating-axis test of two yawed rectangles grown by gap/2 each."""
    pa, pb = a.corners(), b.corners()
    for poly in (pa, pb):
        for i in range(4):
            e = poly[(i + 1) % 4] - poly[i]
            n = np.array([-e[1], e[0]]) / np.linalg.norm(e)
            sa, sb = pa @ n, pb @ n
            if sa.max() + gap / 2 < sb.min() - gap / 2 or sb.max() + gap / 2 < sa.min() - gap / 2:
                return False
    return True


def random_scene(rng: np.random.Generator, n_obstacles: int = 10, gap: float = 0.002,
                 target_xy=None, same_height: bool = False) -> list[Box]:
    """An Env-1-like clutter: target first, obstacles around it at radius
    Exp(0.01) + target length + own size, non-overlapping (gap apart), all on the table."""
    h = rng.uniform(0.005, 0.02)
    length = rng.uniform(max(0.75 * h, 0.01), 0.03)
    width = rng.uniform(max(0.75 * h, 0.01), min(length, 0.03))
    if target_xy is None:
        target_xy = rng.uniform(-0.12, 0.12, 2)
    target = Box(tuple(target_xy), (length, width, h), rng.uniform(-math.pi, math.pi))
    boxes = [target]
    tries = 0
    while len(boxes) < n_obstacles + 1 and tries < 500:
        tries += 1
        ol = rng.uniform(0.01, 0.03)
        ow = rng.uniform(0.01, min(ol, 0.03))
        oh = h if same_height else rng.uniform(0.005, 0.02)
        r = rng.exponential(0.01) + length + ol
        a = rng.uniform(-math.pi, math.pi)
        xy = np.asarray(target_xy) + r * np.array([math.cos(a), math.sin(a)])
        cand = obstacle(xy, (ol, ow, oh), rng.uniform(-math.pi, math.pi), len(boxes))
        if np.any(np.abs(cand.corners()) > TABLE_HALF - 0.002):
            continue
        if any(_overlap(cand, b, gap) for b in boxes):
            continue
        boxes.append(cand)
    return boxes


def default_spec(**changes):
    """The FeatureSpec of the packaged config.toml (with ``changes`` applied)."""
    from dataclasses import replace

    from tso_app.cell import feature_spec
    from tso_app.config import load_config

    return replace(feature_spec(load_config(None)), **changes)


def main() -> None:
    """Timing of heightmap_from_rgbd (1280x720, 640x480) and observe() on a cluttered scene."""
    import time

    from policies.features import observe
    from policies.heightmap import heightmap_from_rgbd
    from policies.mask import detect_target_mask

    spec = default_spec()
    grid = spec.grid()
    boxes = random_scene(np.random.default_rng(3), 12)
    cams = {
        "1280x720": CameraSpec(width=1280, height=720, fovy_deg=2 * math.degrees(math.atan(360 / 894))),
        "640x480": CameraSpec(width=640, height=480, fovy_deg=45.0),
    }
    for name, cam in cams.items():
        frame, T = render_rgbd(boxes, cam)
        heightmap_from_rgbd(frame, T, grid, spec)  # warm caches
        ts = []
        for _ in range(20):
            t0 = time.perf_counter()
            H, C = heightmap_from_rgbd(frame, T, grid, spec)
            ts.append(time.perf_counter() - t0)
        print(f"heightmap_from_rgbd {name}: median {1e3 * np.median(ts):.1f} ms, max {1e3 * max(ts):.1f} ms")
    t0 = time.perf_counter()
    M = detect_target_mask(C, spec, valid=grid.table_mask())
    print(f"detect_target_mask: {1e3 * (time.perf_counter() - t0):.1f} ms")
    ts = []
    for _ in range(20):
        t0 = time.perf_counter()
        observe(H, M, grid, spec, walls=False)
        ts.append(time.perf_counter() - t0)
    print(f"observe: median {1e3 * np.median(ts):.1f} ms, max {1e3 * max(ts):.1f} ms")


if __name__ == "__main__":
    main()
