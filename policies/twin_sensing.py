"""Observations from the twin without a camera: H and the target mask seen straight from above.

Used in fingertip mode (training, large evaluations). Two sources land directly on the
features' TableGrid, so `observe()` runs on them exactly as on a camera's heightmap:
"boxes" rasterises the boxes' exact top surfaces from their poses (fast), "raycast" casts a
ray per cell with MuJoCo (general). Their agreement with the rendered camera's features is
measured by `tso-app bench singulation`.

Neither source sees what a camera sees (noise, colours, light, shapes other than boxes for
"boxes"): a randomised twin is observed through a rendered twin camera instead,
``TwinCameraSensor``, the same features from an RGB-D frame as on the arm.
"""

from __future__ import annotations

import numpy as np

from hardware.sim.box_heightmap import world_box_heightmap
from hardware.sim.camera import TwinCamera
from hardware.sim.raycast import RayGrid, raycast_heightmap
from policies.features import FeatureSpec, Observation, observe, observe_rgbd
from policies.grid import TableGrid


SOURCES = {"boxes": world_box_heightmap, "raycast": raycast_heightmap}


def top_view_images(world, grid: TableGrid, center_xy, window_px: int, method: str = "boxes") -> tuple[np.ndarray, np.ndarray]:
    """(H, raw target mask) on `grid`, computed only in a window of window_px around center_xy
    (cells outside it are left as bare table: the features never look that far)."""
    rows, cols = grid.shape
    rc = grid.xy_to_rc(np.asarray(center_xy, dtype=float))
    half = window_px // 2
    # The window keeps its size against the grid's borders (and is the grid when larger).
    r0 = int(np.clip(int(rc[0]) - half, 0, max(0, rows - window_px)))
    c0 = int(np.clip(int(rc[1]) - half, 0, max(0, cols - window_px)))
    r1, c1 = min(rows, r0 + window_px), min(cols, c0 + window_px)
    x0 = grid.x_min + (c0 + 0.5) * grid.pixel_size
    y0 = grid.y_max - (r0 + 0.5) * grid.pixel_size
    sub = RayGrid(x0, y0, grid.pixel_size, r1 - r0, c1 - c0)
    h, gid = SOURCES[method](world, sub)
    H = np.zeros(grid.shape, np.float32)
    M = np.zeros(grid.shape, bool)
    H[r0:r1, c0:c1] = h
    M[r0:r1, c0:c1] = gid == world.target_geom
    table = grid.table_mask()
    H[~table] = 0.0  # as from a camera: nothing but the table surface counts (walls neither)
    M &= table
    return H, M


class TwinTopViewSensor:
    """observe() -> Observation of the twin's current scene seen straight from above."""

    def __init__(self, twin, spec: FeatureSpec, window_px: int | None = None, method: str = "boxes"):
        if method not in SOURCES:
            raise ValueError(f"unknown top-view source {method!r}; choose one of {', '.join(SOURCES)}")
        self.method = method
        self.twin = twin
        self.spec = spec
        self.grid = spec.grid()
        # The V crop plus the finger patch and margin for the push-target start search.
        # Ray casting pays per cell, so it covers only the V crop plus the finger patch and a
        # margin for the push-target start search; rasterising boxes pays per box, so it
        # covers the whole table (and the records show all of it).
        if window_px is None:
            window_px = max(self.grid.shape) if method == "boxes" else spec.crop_px + 64
        self.window_px = window_px

    @property
    def walls(self) -> bool:
        """The cell's walls (cell geometry, as the app's config says)."""
        return bool(self.twin.settings.cell.walls)

    def images(self) -> tuple[np.ndarray, np.ndarray]:
        w = self.twin.world
        center = w.object_pose(w.target_name)[:2, 3]
        return top_view_images(w, self.grid, center, self.window_px, self.method)

    def observe(self) -> Observation:
        H, M = self.images()
        return observe(H, M, self.grid, self.spec, walls=self.walls)


class TwinCameraSensor:
    """observe() -> Observation of the twin's current scene through a twin camera (its own
    frames: on a randomised twin with the episode's noise), with the camera where the caller
    believes it (``T_table_camera``, OpenCV axes; a fixed camera such as the overhead one)."""

    def __init__(self, twin, spec: FeatureSpec, camera_settings, T_table_camera: np.ndarray):
        self.twin = twin
        self.spec = spec
        self.grid = spec.grid()
        self.camera = TwinCamera(twin, camera_settings)
        self.T_table_camera = np.asarray(T_table_camera, dtype=float)

    @property
    def walls(self) -> bool:
        return bool(self.twin.settings.cell.walls)

    def observe(self) -> Observation:
        frame = self.camera.capture()
        return observe_rgbd(frame, self.T_table_camera, self.grid, self.spec, walls=self.walls)
