"""From captures to a calibration: detect the board in each frame, solve the mount, place the
table (board pose + board-to-table offset), then correct the table by the depth plane.

Eye-in-hand: the board lies on the table; every capture sees it from another flange pose.
Fixed camera: the board is held by the tool for the hand-eye captures; one more capture
(``table_capture``) sees it lying on the table, which places the table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from calibration.board import BoardSpec
from calibration.detection import BoardDetector, BoardNotFound, BoardObservation
from calibration.handeye import HandEyeError, HandEyeSolution, solve_hand_eye
from calibration.plane import Plane, PlaneFitError, depth_points, fit_plane_ransac, table_on_plane, table_points
from calibration.transforms import invert, pose_difference
from hardware.types import Intrinsics, RGBDFrame


class CalibrationFailed(ValueError):
    """The captures do not give a calibration; the message says why and what to change."""


@dataclass
class Capture:
    """One calibration pose: the measured flange pose and the frame taken there."""

    T_base_flange: np.ndarray
    frame: RGBDFrame
    label: str = ""


class PoseResult(NamedTuple):
    index: int
    label: str
    corners: int  # ChArUco corners found (0: board not found)
    pnp_px: float  # RMS of the board pose fit alone
    used: bool
    residual_px: float  # with the final calibration
    residual_mm: float
    residual_deg: float
    note: str  # why it was not used


@dataclass(frozen=True)
class SolveOptions:
    max_pnp_px: float = 2.0  # a board pose fit worse than this is a bad detection (blur, glare)
    plane: bool = True  # correct the table by the depth plane
    plane_threshold: float = 0.004  # m, RANSAC inlier distance (~3 sigma of D415 depth at 0.7 m)
    plane_stride: int = 8  # depth pixels
    plane_max_points: int = 60000
    board_margin: float = 0.02  # m around the board left out of the plane fit
    outlier_factor: float = 3.0
    refine: bool = True


@dataclass
class CalibrationResult:
    mount: str
    intrinsics: Intrinsics
    distortion: np.ndarray
    T_mount: np.ndarray  # T_flange_camera (wrist) or T_base_camera (fixed)
    T_base_table: np.ndarray
    T_base_table_board: np.ndarray  # from the board alone, before the plane correction
    hand_eye: HandEyeSolution
    plane: Plane | None
    poses: list[PoseResult]
    observations: list[BoardObservation | None]
    picture: tuple[RGBDFrame, np.ndarray, BoardObservation | None]  # frame, its T_base_camera, board seen
    notes: list[str] = field(default_factory=list)

    @property
    def T_flange_camera(self) -> np.ndarray | None:
        return self.T_mount if self.mount == "wrist" else None

    @property
    def T_base_camera(self) -> np.ndarray | None:
        return self.T_mount if self.mount == "fixed" else None

    @property
    def poses_used(self) -> int:
        return int(sum(p.used for p in self.poses))

    def rms(self, name: str) -> float:
        v = np.array([getattr(p, name) for p in self.poses if p.used])
        return float(np.sqrt(np.mean(v ** 2))) if len(v) else float("nan")

    @property
    def method(self) -> dict:
        he = self.hand_eye
        return {"hand_eye": he.method, "refined": "reprojection LM over mount and board" if he.refined else "none",
                "hand_eye_methods_px": {k: (None if not math.isfinite(v) else round(v, 4)) for k, v in he.method_px.items()},
                "table": "board pose + board-to-table offset" + (", plane from depth (RANSAC)" if self.plane else "")}

    def plane_correction(self) -> tuple[float, float]:
        """(m, rad) between the board-only table pose and the final one."""
        return pose_difference(self.T_base_table_board, self.T_base_table)


def _detect_all(captures: list[Capture], detector: BoardDetector, opts: SolveOptions):
    obs: list[BoardObservation | None] = []
    notes: list[str] = []
    for c in captures:
        try:
            o = detector.detect(c.frame.color)
        except BoardNotFound as e:
            obs.append(None)
            notes.append(str(e))
            continue
        if o.reprojection_px > opts.max_pnp_px:
            obs.append(None)
            notes.append(f"board pose fit {o.reprojection_px:.2f} px > {opts.max_pnp_px} px")
            continue
        obs.append(o)
        notes.append("")
    return obs, notes


def _board_rect_in_table(spec: BoardSpec, margin: float) -> tuple[np.ndarray, np.ndarray]:
    corners = spec.outline() @ spec.T_table_board[:3, :3].T + spec.T_table_board[:3, 3]
    return corners[:, :2].min(axis=0) - margin, corners[:, :2].max(axis=0) + margin


def _fit_table(views: list[tuple[RGBDFrame, np.ndarray]], T_base_table_board: np.ndarray, spec: BoardSpec,
               table_size: tuple[float, float], opts: SolveOptions) -> Plane:
    pts = []
    for frame, T_base_camera in views:
        pts.append(depth_points(frame.depth, frame.intrinsics.matrix(), T_base_camera, opts.plane_stride))
    P = np.concatenate(pts) if pts else np.zeros((0, 3))
    rect = _board_rect_in_table(spec, opts.board_margin)
    P = table_points(P, T_base_table_board, table_size[0] / 2, table_size[1] / 2, exclude=[rect])
    if len(P) > opts.plane_max_points:
        P = P[np.random.default_rng(0).choice(len(P), opts.plane_max_points, replace=False)]
    return fit_plane_ransac(P, opts.plane_threshold, up=T_base_table_board[:3, 2])


def calibrate(mount: str, captures: list[Capture], spec: BoardSpec, intrinsics: Intrinsics,
              distortion: np.ndarray | None, table_size: tuple[float, float], *,
              table_capture: RGBDFrame | None = None, options: SolveOptions | None = None) -> CalibrationResult:
    """Solve a calibration from captures (see the module docstring). ``table_size``: the
    table's full (x, y) extents, m; the plane fit uses the points inside it. Raises
    CalibrationFailed with the reason."""
    opts = options or SolveOptions()
    if mount == "fixed" and table_capture is None:
        raise CalibrationFailed("a fixed camera needs a capture of the board lying on the table")
    dist = np.zeros(5) if distortion is None else np.asarray(distortion, float).reshape(-1)
    K = intrinsics.matrix()
    detector = BoardDetector(spec, K, dist)
    obs, notes = _detect_all(captures, detector, opts)
    found = [i for i, o in enumerate(obs) if o is not None]
    if len(found) < 3:
        detail = "; ".join(f"pose {i}: {n}" for i, n in enumerate(notes) if n)[:300]
        raise CalibrationFailed(f"the board was found in {len(found)} of {len(captures)} poses, need 3 ({detail})")
    try:
        he = solve_hand_eye(mount, [captures[i].T_base_flange for i in found], [obs[i] for i in found], K, dist,
                            T_board_center=spec.T_board_center, refine=opts.refine,
                            outlier_factor=opts.outlier_factor)
    except HandEyeError as e:
        raise CalibrationFailed(f"hand-eye: {e}") from None
    # Back to indices over all captures.
    n = len(captures)
    used = np.zeros(n, bool)
    px, mm, deg = (np.full(n, np.nan) for _ in range(3))
    for k, i in enumerate(found):
        used[i] = he.used[k]
        px[i], mm[i], deg[i] = he.residual_px[k], he.residual_mm[k], he.residual_deg[k]
    for k, reason in he.rejected:
        notes[found[k]] = reason
    X = he.X
    if mount == "wrist":
        T_base_board = he.S
        picture_frame, picture_T, picture_obs = captures[found[0]].frame, captures[found[0]].T_base_flange @ X, obs[found[0]]
        plane_views = [(captures[i].frame, captures[i].T_base_flange @ X) for i in range(n) if used[i]]
    else:
        try:
            table_obs = detector.detect(table_capture.color)
        except BoardNotFound as e:
            raise CalibrationFailed(f"the board on the table: {e}") from None
        T_base_board = X @ table_obs.T_camera_board
        picture_frame, picture_T, picture_obs = table_capture, X, table_obs
        plane_views = [(table_capture, X)]
    T_base_table_board = T_base_board @ invert(spec.T_table_board)
    plane = None
    T_base_table = T_base_table_board
    extra: list[str] = []
    if opts.plane:
        try:
            plane = _fit_table(plane_views, T_base_table_board, spec, table_size, opts)
            T_base_table = table_on_plane(T_base_table_board, plane)
        except PlaneFitError as e:
            extra.append(f"table plane not fitted ({e}); the table pose is the board's")
    poses = [PoseResult(i, captures[i].label, 0 if obs[i] is None else obs[i].n,
                        float("nan") if obs[i] is None else obs[i].reprojection_px, bool(used[i]),
                        float(px[i]), float(mm[i]), float(deg[i]), notes[i]) for i in range(n)]
    return CalibrationResult(mount, intrinsics, dist, X, T_base_table, T_base_table_board, he, plane, poses, obs,
                             (picture_frame, picture_T, picture_obs), extra)
