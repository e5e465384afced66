"""The quality report beside a calibration file: ``<stem>_report/`` holds ``residuals.txt``
(one line per pose) and ``overlay.png``: a camera image with the table axes, the workspace
box and the board corners (found: green circles; where the calibration puts them: red
crosses) drawn on it. If the calibration is right, the crosses sit in the circles, the axes
start at the table centre and the box stands on the table's edges: a ten-second check."""

from __future__ import annotations

import math
import os
from datetime import datetime
from pathlib import Path

import cv2
import numpy as np

from calibration.board import BoardSpec
from calibration.transforms import invert

# Segments closer to the camera than this (m along the optical axis) are cut off.
_NEAR = 0.05


def report_dir(calibration_file: str | Path) -> Path:
    p = Path(calibration_file)
    return p.parent / f"{p.stem}_report"


def _clip_segment(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The part of segment a-b (camera frame) in front of the near plane."""
    za, zb = a[2], b[2]
    if za < _NEAR and zb < _NEAR:
        return None
    if za < _NEAR:
        a = a + (b - a) * (_NEAR - za) / (zb - za)
    elif zb < _NEAR:
        b = b + (a - b) * (_NEAR - zb) / (za - zb)
    return a, b


def _project(P_cam: np.ndarray, K, dist) -> np.ndarray:
    p, _ = cv2.projectPoints(np.asarray(P_cam, float).reshape(-1, 3), np.zeros(3), np.zeros(3), K, dist)
    return p.reshape(-1, 2)


def _draw_segments(img, segs_cam, K, dist, colour, width) -> None:
    for a, b in segs_cam:
        c = _clip_segment(a, b)
        if c is None:
            continue
        # Long segments bend under distortion: draw them as short pieces.
        pts = _project(np.linspace(c[0], c[1], 20), K, dist)
        pts = np.clip(pts, -1e5, 1e5).round().astype(np.int32)
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, colour, width, cv2.LINE_AA)


def box_edges(lo, hi) -> list[tuple[np.ndarray, np.ndarray]]:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1]) for x in (lo[0], hi[0])])
    pairs = [(0, 1), (2, 3), (0, 2), (1, 3), (4, 5), (6, 7), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)]
    return [(c[i], c[j]) for i, j in pairs]


def overlay_image(color_rgb: np.ndarray, K: np.ndarray, dist: np.ndarray, T_base_camera: np.ndarray,
                  T_base_table: np.ndarray, spec: BoardSpec, workspace: tuple, observation=None,
                  T_camera_board: np.ndarray | None = None, lines: list[str] = ()) -> np.ndarray:
    """The picture (BGR uint8, for cv2.imwrite). ``T_camera_board``: where the calibration
    puts the board in this image (default: on the table where the spec says it lies)."""
    img = cv2.cvtColor(np.ascontiguousarray(color_rgb), cv2.COLOR_RGB2BGR)
    s = max(1, int(round(img.shape[0] / 480)))
    T_cam_table = invert(T_base_camera) @ T_base_table

    def to_cam(P_table: np.ndarray) -> np.ndarray:
        return P_table @ T_cam_table[:3, :3].T + T_cam_table[:3, 3]

    # Workspace box (yellow).
    edges = [(to_cam(a[None])[0], to_cam(b[None])[0]) for a, b in box_edges(*workspace)]
    _draw_segments(img, edges, K, dist, (0, 220, 255), s)
    # Table axes, 10 cm: x red, y green, z blue (BGR).
    o = to_cam(np.zeros((1, 3)))[0]
    for axis, colour in ((0, (0, 0, 255)), (1, (0, 200, 0)), (2, (255, 80, 0))):
        tip = np.zeros(3)
        tip[axis] = 0.1
        _draw_segments(img, [(o, to_cam(tip[None])[0])], K, dist, colour, 2 * s)
    # Board corners: found (green circles) and predicted (red crosses).
    if T_camera_board is None:
        T_camera_board = T_cam_table @ spec.T_table_board
    corners = spec.corners()
    if observation is not None:
        for p in observation.image_points:
            cv2.circle(img, tuple(int(v) for v in np.round(p)), 5 * s, (0, 200, 0), s, cv2.LINE_AA)
        ids = observation.corner_ids
    else:
        ids = np.arange(len(corners))
    P = corners[ids] @ T_camera_board[:3, :3].T + T_camera_board[:3, 3]
    if np.all(P[:, 2] > _NEAR):
        for p in _project(P, K, dist):
            q = tuple(int(v) for v in np.round(p))
            cv2.drawMarker(img, q, (0, 0, 255), cv2.MARKER_CROSS, 8 * s, s, cv2.LINE_AA)
    y = 22 * s
    for text in lines:
        cv2.putText(img, text, (10 * s, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * s, (0, 0, 0), 3 * s, cv2.LINE_AA)
        cv2.putText(img, text, (10 * s, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * s, (255, 255, 255), s, cv2.LINE_AA)
        y += 20 * s
    return img


def _fmt(v: float, digits: int = 2) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"


def residual_table(result) -> str:
    """The per-pose residuals as aligned text."""
    rows = [f"{'pose':>4} {'label':<14} {'corners':>7} {'pnp px':>7} {'used':>4} {'px':>6} {'mm':>7} {'deg':>6}  note"]
    for p in result.poses:
        rows.append(f"{p.index:>4} {p.label[:14]:<14} {p.corners:>7} {_fmt(p.pnp_px):>7} {'yes' if p.used else 'no':>4} "
                    f"{_fmt(p.residual_px):>6} {_fmt(p.residual_mm):>7} {_fmt(p.residual_deg, 3):>6}  {p.note}")
    rows.append(f"RMS over {result.poses_used} poses used: {_fmt(result.rms('residual_px'))} px, "
                f"{_fmt(result.rms('residual_mm'))} mm, {_fmt(result.rms('residual_deg'), 3)} deg")
    return "\n".join(rows)


def write_report(calibration_file: str | Path, result, spec: BoardSpec, workspace: tuple,
                 header: list[str] = (), footer: list[str] = ()) -> Path:
    """Write ``<stem>_report/`` beside the file (an older report there is kept, renamed with
    its time); returns the folder."""
    out = report_dir(calibration_file)
    if out.exists():
        stamp = datetime.fromtimestamp(out.stat().st_mtime).strftime("%Y%m%d-%H%M%S")
        old = out.with_name(f"{out.name}.{stamp}.bak")
        k = 1
        while old.exists():
            old = out.with_name(f"{out.name}.{stamp}-{k}.bak")
            k += 1
        os.replace(out, old)
    out.mkdir(parents=True)
    text = [*header, "", residual_table(result), *footer]
    (out / "residuals.txt").write_text("\n".join(text) + "\n")
    frame, T_base_camera, obs = result.picture
    lines = [f"{result.mount} camera, {result.poses_used} poses, residual {_fmt(result.rms('residual_px'))} px / "
             f"{_fmt(result.rms('residual_mm'))} mm / {_fmt(result.rms('residual_deg'), 3)} deg",
             "green o: corners found   red +: where the calibration puts them",
             "axes: table x red, y green, z blue (10 cm)   yellow: workspace box"]
    img = overlay_image(frame.color, result.intrinsics.matrix(), result.distortion, T_base_camera,
                        result.T_base_table, spec, workspace, obs, lines=lines)
    cv2.imwrite(str(out / "overlay.png"), img)
    return out
