"""Target mask M by colour (paper, Section III-A3) and the target's geometry from it.

The target has a distinct colour (red in the twin). Detection on the orthographic colour image:
HSV thresholds (two ranges, since red wraps around hue 0), a morphological opening against
speckle, the largest connected component, then filled to its convex hull. The target position
is the centroid of that hull; its height a high percentile of H inside it (robust to edge
pixels and depth noise); its size b the half of the longer side of the hull's minimum-area
rectangle. Finally the mask grows by a cell or two into the heightmap rim at the target's
height (see ``grow_into_rim``), so the target's own edge never reads as a touching obstacle.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from policies.grid import TableGrid

__all__ = [
    "TargetNotVisible",
    "TargetGeometry",
    "color_mask",
    "detect_target_mask",
    "largest_component",
    "fill_convex_hull",
    "target_geometry",
]


class TargetNotVisible(ValueError):
    """The target's mask has fewer pixels than spec.min_target_pixels (occluded, fallen off the
    table, out of view, or the colour thresholds do not match the lighting)."""

    frame = None  # the camera frame of that look, when the perception that made it attaches it (run records)


def color_mask(color_rgb: np.ndarray, spec) -> np.ndarray:
    """Raw HSV threshold mask (bool) of an RGB uint8 image, both hue ranges of the spec."""
    hsv = cv2.cvtColor(np.ascontiguousarray(color_rgb, dtype=np.uint8), cv2.COLOR_RGB2HSV)
    m1 = cv2.inRange(hsv, np.array(spec.target_hsv_low, np.uint8), np.array(spec.target_hsv_high, np.uint8))
    m2 = cv2.inRange(hsv, np.array(spec.target_hsv_low2, np.uint8), np.array(spec.target_hsv_high2, np.uint8))
    return (m1 | m2) > 0


def _window(mask_u8: np.ndarray, margin: int) -> tuple[slice, slice] | None:
    """(rows, cols) slices of the bounding box of a mask's nonzero pixels grown by ``margin``
    (clipped to the image), or None for an empty mask.

    The mask operations here are local (connected components, a small opening, a hull, a
    few dilations), so they give on this window exactly what they give on the whole grid,
    and the window is usually a few percent of it."""
    x, y, w, h = cv2.boundingRect(mask_u8)
    if w == 0 or h == 0:
        return None
    rows, cols = mask_u8.shape[:2]
    return (slice(max(y - margin, 0), min(y + h + margin, rows)), slice(max(x - margin, 0), min(x + w + margin, cols)))


def _as_u8(mask: np.ndarray) -> np.ndarray:
    m = np.asarray(mask)
    if m.dtype == bool:
        return m.view(np.uint8)
    return (m != 0).view(np.uint8)


def largest_component(mask: np.ndarray) -> np.ndarray:
    """The largest 8-connected component of a bool mask (empty mask stays empty)."""
    m = _as_u8(mask)
    out = np.zeros(m.shape, bool)
    win = _window(m, 1)
    if win is None:
        return out
    n, labels, stats, _ = cv2.connectedComponentsWithStats(np.ascontiguousarray(m[win]), connectivity=8)
    if n <= 1:
        return out
    areas = stats[1:, cv2.CC_STAT_AREA]
    k = 1 + int(np.argmax(areas))
    if np.count_nonzero(areas == areas[k - 1]) > 1:
        # A tie: the first label wins, and label order is the whole image's business.
        n, labels, stats, _ = cv2.connectedComponentsWithStats(np.ascontiguousarray(m), connectivity=8)
        return labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    out[win] = labels == k
    return out


def fill_convex_hull(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mask filled to the convex hull of its pixels, hull vertices as N x 2 (row, col))."""
    m = _as_u8(mask)
    pts = cv2.findNonZero(m)
    if pts is None:
        return np.zeros(m.shape, bool), np.zeros((0, 2), np.int64)
    hull = cv2.convexHull(pts)  # N x 1 x 2, (x=col, y=row)
    out = np.zeros(m.shape, np.uint8)
    cv2.fillConvexPoly(out, hull, 1)
    out = out.view(bool) | m.view(bool)  # fillConvexPoly's edge rounding never drops a mask pixel
    hull_rc = hull.reshape(-1, 2)[:, ::-1].astype(np.int64)
    return out, hull_rc


def _check_pixels(n: int, spec) -> None:
    if n < spec.min_target_pixels:
        raise TargetNotVisible(
            f"target mask has {n} pixels, fewer than min_target_pixels={spec.min_target_pixels}"
        )


def detect_target_mask(color_rgb: np.ndarray, spec, valid: np.ndarray | None = None) -> np.ndarray:
    """Target mask M (bool) from an orthographic RGB image: thresholds, opening, largest
    component, convex hull. ``valid`` (bool, same size) limits the search, e.g. to the table.
    Raises TargetNotVisible when the filled component has fewer than spec.min_target_pixels
    pixels: the count is the hull's, so holes that depth noise punches into the target (a hole
    has no colour) do not count against it."""
    raw = color_mask(color_rgb, spec)
    if valid is not None:
        raw &= valid
    k = int(spec.mask_open_px)
    out = np.zeros(raw.shape, bool)
    win = _window(raw.view(np.uint8), k + 1)
    if win is None:
        _check_pixels(0, spec)
        return out
    raw = np.ascontiguousarray(raw[win])
    if k > 1:
        # The opening only picks the component (speckle and thin bridges go); the pixels kept
        # are the raw ones near it, so the opening does not round off the target's corners.
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
        opened = cv2.morphologyEx(raw.view(np.uint8), cv2.MORPH_OPEN, kernel)
        comp = largest_component(opened.view(bool))
        m = largest_component(raw & cv2.dilate(comp.view(np.uint8), kernel).view(bool))
    else:
        m = largest_component(raw)
    hull = fill_convex_hull(m)[0]
    _check_pixels(int(np.count_nonzero(hull)), spec)
    out[win] = hull
    return out


def grow_into_rim(mask: np.ndarray, H: np.ndarray, target_height: float, spec) -> np.ndarray:
    """Grow the mask by up to spec.mask_grow_px cells into adjacent elevated cells no taller
    than the target (obstacle_min_height < H <= target_height + finger_margin).

    The heightmap's footprint of an object is about half a cell wider than its colour mask
    (a cell takes the highest point that falls in it, while a rim cell's colour is often a
    blend that fails the thresholds). Left alone, that rim reads as an obstacle touching the
    target, and the target would never count as singulated.
    """
    n = int(spec.mask_grow_px)
    if n <= 0 or target_height <= spec.obstacle_min_height:
        return mask
    # any elevated cell up to the target's top: rim cells often hold only a side-face point
    win = _window(mask.view(np.uint8), n + 1)
    if win is None:
        return mask
    Hw = H[win]
    allowed = (Hw > spec.obstacle_min_height) & (Hw <= target_height + spec.finger_margin)
    kernel = np.ones((3, 3), np.uint8)
    out = np.ascontiguousarray(mask[win])
    for _ in range(n):
        grown = cv2.dilate(out.view(np.uint8), kernel).view(bool) & allowed
        grown |= out
        if np.array_equal(grown, out):
            break
        out = grown
    full = mask.copy()
    full[win] = out
    return full


@dataclass(frozen=True)
class TargetGeometry:
    mask: np.ndarray  # bool, largest component filled to its convex hull, grown into the rim
    xy: np.ndarray  # (2,) hull centroid (before the rim growth), table frame
    height: float  # target top above the table
    half_size: float  # b: half of the longer side of the minimum-area rectangle
    hull_xy: np.ndarray  # N x 2 hull vertices (cell centres), table frame
    pixels: int  # pixels of the largest component filled to its hull (what min_target_pixels is held to)


def target_geometry(M: np.ndarray, H: np.ndarray | None, grid: TableGrid, spec) -> TargetGeometry:
    """Geometry of the target from any mask on ``grid`` (raw or already hull-filled)."""
    comp = largest_component(np.asarray(M, bool))
    filled, hull_rc = fill_convex_hull(comp)
    n = int(np.count_nonzero(filled))  # as detect_target_mask counts: holes are no evidence against it
    _check_pixels(n, spec)
    # the centroid's moments, on the target's window (sums of whole numbers: exact)
    win = _window(filled.view(np.uint8), 0)
    rr, cc = np.nonzero(filled[win])
    m00 = float(rr.size)
    rc = np.array([(float(rr.sum()) + win[0].start * m00) / m00, (float(cc.sum()) + win[1].start * m00) / m00])
    xy = grid.rc_to_xy(rc)
    if H is not None:
        H = np.asarray(H)
        height = float(np.percentile(H[win][filled[win]], spec.target_height_percentile))
        filled = grow_into_rim(filled, H, height, spec)
    else:
        height = 0.0
    (_, _), (w, h), _ = cv2.minAreaRect(hull_rc[:, ::-1].astype(np.float32).reshape(-1, 1, 2))
    half = 0.5 * (max(w, h) + 1.0) * grid.pixel_size  # +1: hull runs through pixel centres
    return TargetGeometry(
        mask=filled,
        xy=xy,
        height=max(height, 0.0),
        half_size=float(half),
        hull_xy=grid.rc_to_xy(hull_rc),
        pixels=n,
    )
