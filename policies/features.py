"""Features of one observation (paper, Section III-A3): heightmap H, target mask M, the target's
position / height / size, its distances to the table edges, and the visual states V of the two
pushing primitives (eq. 1 and eq. 2).

``observe(H, M, grid, spec)`` works from any H / M pair on a ``TableGrid`` (the twin may hand
them straight from ray casting); ``observe_rgbd(frame, T_table_camera, grid, spec)`` builds them
from a camera frame first.

This module does not import the app (``tso_app``): the app builds a ``FeatureSpec`` from its
config sections with ``FeatureSpec.from_mapping``.
"""

from __future__ import annotations

import math
import time
from dataclasses import MISSING, asdict, dataclass, field, fields

import cv2
import numpy as np

from policies.grid import TableGrid
from policies.heightmap import project_rgbd
from policies.table_level import TableLevel
from policies.mask import TargetNotVisible, detect_target_mask, target_geometry
from policies.visual_state import visual_states

__all__ = ["FeatureSpec", "Observation", "observe", "observe_rgbd", "TargetNotVisible"]


def _int3(name: str, v) -> tuple[int, int, int]:
    t = tuple(int(x) for x in v)
    if len(t) != 3:
        raise ValueError(f"FeatureSpec.{name} must have 3 values (H, S, V), got {v!r}")
    return t  # type: ignore[return-value]


@dataclass(frozen=True, kw_only=True)
class FeatureSpec:
    """Everything the features and primitives depend on. SI units (metres).

    A policy bundle records ``to_dict()`` of the spec it was trained with; the app refuses a
    bundle whose spec differs from its own.
    """

    # From the config ([features], [table], [episode], [robot]): no defaults here, the
    # config file is the one place they live.
    pixel_size: float  # heightmap resolution, m per cell
    crop_px: int  # V crop around the target before pooling
    pooled_px: int  # V side after average pooling (crop_px / pooled_px per side)
    obstacle_min_height: float  # heights at or below this count as table
    finger_margin: float  # push-obstacle height above the target top
    target_hsv_low: tuple[int, int, int]  # OpenCV HSV (H 0-179)
    target_hsv_high: tuple[int, int, int]
    target_hsv_low2: tuple[int, int, int]  # red wraps around H = 0
    target_hsv_high2: tuple[int, int, int]
    min_target_pixels: int
    table_size_x: float
    table_size_y: float
    d_sing: float
    push_target_distance: tuple[float, float]
    push_obstacle_distance: float  # plus the target's half-size b (paper: d_sing + b)
    slide_distance: float
    slide_push_distance: float
    wall_near_distance: float
    fingertip_radius: float
    # not in the config file (fixed by this implementation; recorded in bundles)
    grid_margin: float = 0.02  # grid coverage beyond each table edge
    finger_clearance: float = 0.003  # horizontal clearance around the finger at p1
    p1_edge_margin: float = 0.0  # push-target invalid if p1 is closer to an edge (real-robot code: 0.03)
    slide_press_depth: float = 0.002  # slide: fingertip pressed this far into the target top
    target_height_percentile: float = 90.0
    mask_open_px: int = 3  # morphological opening of the colour mask (kernel side, px)
    mask_grow_px: int = 2  # grow M this far into the heightmap rim at the target's height
    push_obstacle_min_pixels: int = 4  # pooled V_push_obstacle pixels > 0.75 to be valid
    singulation_min_obstacle_pixels: int = 5  # smaller obstacle specks are noise
    max_point_height: float = 0.30  # points higher above the table are ignored (arm, tool)
    carve_tolerance: float = 0.003  # hole filling: depth seen this far past a guess refutes it

    def __post_init__(self) -> None:
        for name in ("target_hsv_low", "target_hsv_high", "target_hsv_low2", "target_hsv_high2"):
            object.__setattr__(self, name, _int3(name, getattr(self, name)))
        ptd = tuple(float(x) for x in self.push_target_distance)
        if len(ptd) != 2 or not (0 < ptd[0] <= ptd[1]):
            raise ValueError(f"FeatureSpec.push_target_distance must be [min, max] with 0 < min <= max, got {ptd}")
        object.__setattr__(self, "push_target_distance", ptd)
        positive = ("pixel_size", "table_size_x", "table_size_y", "fingertip_radius", "d_sing",
                    "push_obstacle_distance", "slide_distance", "slide_push_distance")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"FeatureSpec.{name} must be > 0, got {getattr(self, name)!r}")
        if self.crop_px <= 0 or self.pooled_px <= 0 or self.crop_px % self.pooled_px:
            raise ValueError(
                f"FeatureSpec.crop_px ({self.crop_px}) must be a positive multiple of pooled_px ({self.pooled_px})"
            )
        if self.crop_px % 2:
            raise ValueError(f"FeatureSpec.crop_px must be even, got {self.crop_px}")
        if not 0 < self.target_height_percentile <= 100:
            raise ValueError("FeatureSpec.target_height_percentile must be in (0, 100]")

    # -- construction from the app's config ---------------------------------------------------
    # section -> {config key: field name}; keys listed with None belong to others and are ignored
    _SECTIONS = {
        "features": None,  # keys are field names; unknown keys are refused
        "episode": {
            "d_sing": "d_sing",
            "push_target_distance": "push_target_distance",
            "push_obstacle_distance": "push_obstacle_distance",
            "slide_distance": "slide_distance",
            "slide_push_distance": "slide_push_distance",
            "wall_near_distance": "wall_near_distance",
        },
        "table": {"size_x": "table_size_x", "size_y": "table_size_y"},
        "robot": {"fingertip_radius": "fingertip_radius"},
    }

    @classmethod
    def from_mapping(cls, mapping) -> "FeatureSpec":
        """Build from a flat mapping of field names, or from config sections.

        Sections (values that are mappings) are read by name: ``features`` (keys are field
        names), ``episode`` (d_sing, push distances, slide_*, wall_near_distance), ``table``
        (size_x, size_y), ``robot`` (fingertip_radius). Other keys in those sections and other
        sections belong to other parts and are ignored.
        A flat (top-level, non-mapping) key that is not a field is refused.
        """
        names = {f.name for f in fields(cls)}
        kw: dict = {}
        for key, value in dict(mapping).items():
            if isinstance(value, dict) or hasattr(value, "items"):
                section = cls._SECTIONS.get(key, "ignore")
                if section == "ignore":
                    continue
                value = dict(value)
                if section is None:
                    unknown = sorted(set(value) - names)
                    if unknown:
                        raise ValueError(f"[{key}] unknown feature keys {unknown}; valid: {sorted(names)}")
                    kw.update(value)
                    continue
                for k, v in value.items():
                    if k in section:
                        kw[section[k]] = v
            else:
                if key not in names:
                    raise ValueError(f"unknown FeatureSpec key {key!r}; valid: {sorted(names)}")
                kw[key] = value
        missing = sorted(f.name for f in fields(cls) if f.name not in kw and f.default is MISSING
                         and f.default_factory is MISSING)
        if missing:
            raise ValueError(f"FeatureSpec: missing {missing}")
        return cls(**kw)

    def to_dict(self) -> dict:
        """Plain JSON-able dict of every field (for policy bundle manifests)."""
        d = asdict(self)
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}

    def grid(self) -> TableGrid:
        return TableGrid.from_spec(self)

    @property
    def pool_factor(self) -> int:
        return self.crop_px // self.pooled_px

    @property
    def finger_reach(self) -> float:
        """m: how far from its centre the finger keeps clear (fingertip_radius + finger_clearance):
        the half side of the free patch a start needs, and its distance from a wall."""
        return self.fingertip_radius + self.finger_clearance


@dataclass(frozen=True, eq=False)
class Observation:
    """The features of one observation. Images are on ``grid`` (see policies.grid).

    H:               float32 heights above the table (m), 0 outside the table
    M:               bool target mask, the largest colour component filled to its convex hull
                     (and grown up to mask_grow_px cells into the rim at the target's height)
    target_xy:       (2,) centroid of the mask's convex hull, table frame (m)
    target_height:   height of the target top above the table (a high percentile of H in M)
    target_half_size: b, the half of the longer side of the mask's minimum-area rectangle (m)
    target_hull:     N x 2 hull vertices, table frame
    edge_distances:  (4,) target centre to the +x, -x, +y, -y table edges (m)
    edge_gaps:       (4,) nearest target hull point to the same edges (m)
    wall_distances:  edge_distances when the table has walls (their inner faces are the
                     edges), else None
    V_push_target:   pooled_px x pooled_px float32, eq. (1), centred on the target
    V_push_obstacle: pooled_px x pooled_px float32, eq. (2): taller obstacles in the push disc
    push_obstacle_radius: push-obstacle disc radius = push_obstacle_distance + b (m)
    finger_blocked:  bool image: True where a finger patch centred there would touch
                     something other than table, or a wall (used for push-target p1)
    spec:            the FeatureSpec it was computed with
    walls:           whether the cell has walls on the table edges (cell geometry, [table] walls)
    color:           the orthographic colour image (RGB uint8) when built from a frame, of the
                     cells above the table level (what the mask reads; black elsewhere)
    """

    H: np.ndarray
    M: np.ndarray
    grid: TableGrid
    target_xy: np.ndarray
    target_height: float
    target_half_size: float
    target_hull: np.ndarray
    target_pixels: int
    edge_distances: np.ndarray
    edge_gaps: np.ndarray
    wall_distances: np.ndarray | None
    V_push_target: np.ndarray
    V_push_obstacle: np.ndarray
    push_obstacle_radius: float
    finger_blocked: np.ndarray
    spec: FeatureSpec
    walls: bool = False
    color: np.ndarray | None = field(default=None, repr=False)
    # the table plane the camera saw, when built from a frame
    table_level: TableLevel | None = None

    @property
    def target_rc(self) -> np.ndarray:
        """Integer (row, col) of the cell holding the target centre."""
        return self.grid.xy_to_rc(self.target_xy)

    @property
    def obstacles(self) -> np.ndarray:
        """Bool image: obstacle cells (H above obstacle_min_height, not target)."""
        return (self.H > self.spec.obstacle_min_height) & ~self.M


def _edge_distances(xy: np.ndarray, grid: TableGrid) -> np.ndarray:
    hx, hy = 0.5 * grid.size_x, 0.5 * grid.size_y
    return np.array([hx - xy[0], xy[0] + hx, hy - xy[1], xy[1] + hy], dtype=float)


def _edge_gaps(hull: np.ndarray, grid: TableGrid) -> np.ndarray:
    hx, hy = 0.5 * grid.size_x, 0.5 * grid.size_y
    return np.array(
        [hx - hull[:, 0].max(), hull[:, 0].min() + hx, hy - hull[:, 1].max(), hull[:, 1].min() + hy],
        dtype=float,
    )


def finger_blocked_map(H: np.ndarray, M: np.ndarray, grid: TableGrid, spec: FeatureSpec,
                       walls: bool = False) -> np.ndarray:
    """True where a square patch of side 2*(fingertip_radius + finger_clearance) centred on the
    cell sees anything but table (H > obstacle_min_height, or target). With ``walls`` (their
    inner faces are the table edges, and the heightmap does not show them) also every cell
    whose centre is closer than fingertip_radius + finger_clearance to a table edge: a finger
    put down there would stand in a wall."""
    occupied = ((H > spec.obstacle_min_height) | M).astype(np.uint8)
    reach = spec.finger_reach
    half = int(math.ceil(reach / grid.pixel_size - 0.5))
    side = 2 * half + 1
    kernel = np.ones((side, side), np.uint8)
    blocked = cv2.dilate(occupied, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    if walls:
        X, Y = grid.cell_centres()
        blocked |= ~grid.on_table(np.stack([X, Y], axis=-1), reach)
    return blocked


def observe(
    H: np.ndarray,
    M: np.ndarray,
    grid: TableGrid,
    spec: FeatureSpec,
    *,
    walls: bool,
    color: np.ndarray | None = None,
    table_level: TableLevel | None = None,
) -> Observation:
    """Features from a heightmap and a target mask on ``grid``.

    M may be a raw mask (the colour detector's, or the twin's ray-cast target pixels): it is
    reduced to its largest component, filled to its convex hull and grown into the heightmap
    rim here (policies.mask.target_geometry). Raises TargetNotVisible when the component has
    fewer than ``spec.min_target_pixels`` pixels. ``walls``: the cell has walls on the table
    edges (cell geometry, not part of the spec).
    """
    H = np.asarray(H, dtype=np.float32)
    M = np.asarray(M).astype(bool)
    if H.shape != grid.shape or M.shape != grid.shape:
        raise ValueError(f"H {H.shape} and M {M.shape} must have the grid's shape {grid.shape}")
    if abs(grid.pixel_size - spec.pixel_size) > 1e-12:
        raise ValueError(f"grid pixel_size {grid.pixel_size} differs from the spec's {spec.pixel_size}")
    walls = bool(walls)

    geo = target_geometry(M, H, grid, spec)
    M = geo.mask
    edge = _edge_distances(geo.xy, grid)
    radius = spec.push_obstacle_distance + geo.half_size
    center_rc = grid.xy_to_rc(geo.xy)
    V_pt, V_po = visual_states(H, M, center_rc, geo.height, radius / grid.pixel_size, spec)
    obs = Observation(
        H=H,
        M=M,
        grid=grid,
        target_xy=geo.xy,
        target_height=geo.height,
        target_half_size=geo.half_size,
        target_hull=geo.hull_xy,
        target_pixels=geo.pixels,
        edge_distances=edge,
        edge_gaps=_edge_gaps(geo.hull_xy, grid),
        wall_distances=edge.copy() if walls else None,
        V_push_target=V_pt,
        V_push_obstacle=V_po,
        push_obstacle_radius=float(radius),
        finger_blocked=finger_blocked_map(H, M, grid, spec, walls),
        spec=spec,
        walls=walls,
        color=color,
        table_level=table_level,
    )
    return obs


def observe_rgbd(
    frame,
    T_table_camera: np.ndarray,
    grid: TableGrid,
    spec: FeatureSpec,
    *,
    walls: bool,
    timings: dict | None = None,
) -> Observation:
    """Features from an RGB-D frame (hardware.types.RGBDFrame) whose camera pose in the table
    frame is T_table_camera (4x4, OpenCV camera axes). Raises TargetNotVisible.

    ``timings``: a dict to add each stage's wall time to (ms): "heightmap", "mask" and
    "visual_states" (the target's geometry, V and the finger map)."""
    t0 = time.perf_counter()
    # Colour only where the mask reads it (above the table level); the record's picture asks
    # for the rest (heightmap_from_rgbd).
    hm = project_rgbd(frame, T_table_camera, grid, spec, colors="above")
    H, color = hm.H, hm.color
    t1 = time.perf_counter()
    # The target stands on the table (it is at least a centimetre tall), so target-coloured
    # cells at table level are colour bleeding from its edges (mixed pixels), not target.
    M = detect_target_mask(color, spec, valid=grid.table_mask() & (H > spec.obstacle_min_height))
    t2 = time.perf_counter()
    obs = observe(H, M, grid, spec, walls=walls, color=color, table_level=hm.level)
    if timings is not None:
        t3 = time.perf_counter()
        for k, dt in (("heightmap", t1 - t0), ("mask", t2 - t1), ("visual_states", t3 - t2)):
            timings[k] = timings.get(k, 0.0) + dt * 1e3
    return obs
