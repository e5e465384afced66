"""The target's colour as HSV ranges (OpenCV: H 0-179, S and V 0-255) from a frame with the
target on the table, for ``[features] target_hsv_*``.

Finding it: with a pixel given (a person's click), the connected region around it of similar
hue and saturation; without one, the largest strongly coloured blob inside ``valid`` (e.g.
the table), since the table and the board are grey. The ranges then cover the region's hues
(circularly: red wraps around H = 0, which is why the config holds two ranges) widened by a
margin, and every saturation and value above the region's darkest and palest few percent.
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np

HSV = tuple[int, int, int]


class TargetNotFound(ValueError):
    """No coloured region that can be the target."""


class HsvRanges(NamedTuple):
    """Two (low, high) ranges; the second equals the first unless the hues wrap around 0."""

    low: HSV
    high: HSV
    low2: HSV
    high2: HSV

    def pairs(self) -> list[tuple[np.ndarray, np.ndarray]]:
        return [(np.array(self.low, np.uint8), np.array(self.high, np.uint8)),
                (np.array(self.low2, np.uint8), np.array(self.high2, np.uint8))]


def to_hsv(color_rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.ascontiguousarray(color_rgb, dtype=np.uint8), cv2.COLOR_RGB2HSV)


def mask_of(color_rgb: np.ndarray, ranges: HsvRanges) -> np.ndarray:
    """Bool mask of the pixels inside either range."""
    hsv = to_hsv(color_rgb)
    m = np.zeros(hsv.shape[:2], bool)
    for lo, hi in ranges.pairs():
        m |= cv2.inRange(hsv, lo, hi) > 0
    return m


def _hue_diff(h: np.ndarray, ref: float) -> np.ndarray:
    """Signed hue difference h - ref on the 180-step circle, in [-90, 90)."""
    return (h.astype(float) - ref + 90.0) % 180.0 - 90.0


def _circular_mean(h: np.ndarray) -> float:
    a = h.astype(float) * (2 * np.pi / 180.0)
    return float(np.degrees(np.arctan2(np.sin(a).mean(), np.cos(a).mean())) / 2.0) % 180.0


def _largest(mask: np.ndarray) -> np.ndarray:
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    return labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


def find_target(color_rgb: np.ndarray, *, valid: np.ndarray | None = None, pixel: tuple[int, int] | None = None,
                min_saturation: int = 90, min_pixels: int = 30, hue_tolerance: float = 12.0) -> np.ndarray:
    """Bool mask of the target (see the module docstring). ``pixel``: (u, v) on the target."""
    hsv = to_hsv(color_rgb)
    H, S, V = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    if pixel is not None:
        u, v = int(pixel[0]), int(pixel[1])
        if not (0 <= v < H.shape[0] and 0 <= u < H.shape[1]):
            raise TargetNotFound(f"pixel ({u}, {v}) is outside the {H.shape[1]}x{H.shape[0]} image")
        win = (slice(max(v - 2, 0), v + 3), slice(max(u - 2, 0), u + 3))
        h0, s0 = _circular_mean(H[win]), float(np.median(S[win]))
        if s0 < 40:
            raise TargetNotFound(f"pixel ({u}, {v}) is grey (saturation {s0:.0f}); click on the target's colour")
        cand = (np.abs(_hue_diff(H, h0)) <= hue_tolerance) & (S >= 0.5 * s0) & (V >= 30)
        n, labels = cv2.connectedComponents(cand.astype(np.uint8), connectivity=8)
        if labels[v, u] == 0:
            raise TargetNotFound(f"pixel ({u}, {v}) is not on a region of one colour")
        mask = labels == labels[v, u]
    else:
        cand = (S >= min_saturation) & (V >= 40)
        if valid is not None:
            cand &= valid
        cand = cv2.morphologyEx(cand.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)) > 0
        mask = _largest(cand)
    if mask.sum() < min_pixels:
        raise TargetNotFound(f"no coloured region of at least {min_pixels} pixels (found {int(mask.sum())}); "
                             "is the target on the table and in view?")
    return mask


def hsv_ranges(color_rgb: np.ndarray, mask: np.ndarray, *, hue_margin: int = 6, sat_margin: int = 40,
               val_margin: int = 50, percentile: float = 2.0) -> HsvRanges:
    """HSV ranges that cover the masked pixels (their central 100 - 2 x percentile %, widened
    by the margins), split in two where the hues wrap around 0."""
    hsv = to_hsv(color_rgb)[mask]
    if len(hsv) == 0:
        raise TargetNotFound("empty target mask")
    h, s, v = hsv[:, 0], hsv[:, 1].astype(float), hsv[:, 2].astype(float)
    centre = _circular_mean(h)
    d = _hue_diff(h, centre)
    lo = int(np.floor(centre + np.percentile(d, percentile) - hue_margin))
    hi = int(np.ceil(centre + np.percentile(d, 100 - percentile) + hue_margin))
    s_lo = int(max(30, np.percentile(s, percentile) - sat_margin))
    v_lo = int(max(30, np.percentile(v, percentile) - val_margin))
    if hi - lo >= 179:
        lo, hi = 0, 179  # the hues go all round (should not happen for one coloured object)
    if lo < 0:
        return HsvRanges((0, s_lo, v_lo), (hi, 255, 255), (180 + lo, s_lo, v_lo), (179, 255, 255))
    if hi > 179:
        return HsvRanges((lo, s_lo, v_lo), (179, 255, 255), (0, s_lo, v_lo), (hi - 180, 255, 255))
    return HsvRanges((lo, s_lo, v_lo), (hi, 255, 255), (lo, s_lo, v_lo), (hi, 255, 255))


def mask_picture(color_rgb: np.ndarray, mask: np.ndarray, ranges: HsvRanges, title: str = "") -> np.ndarray:
    """BGR picture to check by eye: the frame dimmed outside the mask, the mask's outline in
    green, and the ranges written on it."""
    img = cv2.cvtColor(np.ascontiguousarray(color_rgb), cv2.COLOR_RGB2BGR)
    out = (img * 0.35).astype(np.uint8)
    out[mask] = img[mask]
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(out, contours, -1, (0, 255, 0), 2)
    s = max(1, int(round(img.shape[0] / 480)))
    texts = [title, f"range 1: {list(ranges.low)} .. {list(ranges.high)}",
             f"range 2: {list(ranges.low2)} .. {list(ranges.high2)}", f"{int(mask.sum())} pixels"]
    y = 22 * s
    for t in (t for t in texts if t):
        cv2.putText(out, t, (10 * s, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * s, (255, 255, 255), s, cv2.LINE_AA)
        y += 20 * s
    return out
