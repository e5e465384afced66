"""Visual state representations V (paper, eq. 1 and eq. 2, Section III-A3 and III-C2).

Both H and M are translated so the target centre sits at the crop's centre pixel (index
crop_px // 2 on both axes; integer shift, zero padding outside the grid), cropped to
crop_px x crop_px, fused, and average-pooled (crop_px / pooled_px per side; 2x2 by default).

eq. (1), push-target:   V = 1 on obstacles (H > obstacle_min_height and not target),
                        0.5 on the target (M), 0 on the table.
eq. (2), push-obstacle: V = 1 only on obstacles the finger can reach: taller than the target
                        top + finger_margin (the push height; shorter ones pass under the finger)
                        and inside the push disc of radius push_obstacle_distance + b around
                        the target centre; 0.5 on the target; 0 elsewhere.

The image keeps the grid's orientation (policies.grid: +x right, +y up). An optional rotation
(data augmentation) turns the scene counter-clockwise in the table frame by ``rotation`` radians
about the target centre, before fusion (nearest neighbour, so V keeps its three values before
pooling).
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

__all__ = [
    "crop_centered",
    "rotate_about_center",
    "fuse_push_target",
    "fuse_push_obstacle",
    "average_pool",
    "push_target_state",
    "push_obstacle_state",
    "visual_states",
]


def crop_centered(img: np.ndarray, center_rc, size: int, fill=0) -> np.ndarray:
    """size x size (x channels) crop of ``img`` whose pixel (size//2, size//2) is
    ``img[center_rc]``; parts outside ``img`` are ``fill``."""
    r, c = int(center_rc[0]), int(center_rc[1])
    half = size // 2
    r0, c0 = r - half, c - half
    out = np.full((size, size) + img.shape[2:], fill, dtype=img.dtype)
    sr0, sc0 = max(r0, 0), max(c0, 0)
    sr1, sc1 = min(r0 + size, img.shape[0]), min(c0 + size, img.shape[1])
    if sr1 > sr0 and sc1 > sc0:
        out[sr0 - r0 : sr1 - r0, sc0 - c0 : sc1 - c0] = img[sr0:sr1, sc0:sc1]
    return out


def rotate_about_center(img: np.ndarray, angle: float) -> np.ndarray:
    """Rotate a square image about pixel (n//2, n//2) by ``angle`` radians counter-clockwise
    as displayed (= counter-clockwise in the table frame), nearest neighbour, zero fill."""
    n = img.shape[0]
    c = float(n // 2)
    A = cv2.getRotationMatrix2D((c, c), math.degrees(angle), 1.0)
    src = img.astype(np.uint8) if img.dtype == bool else img
    out = cv2.warpAffine(src, A, (img.shape[1], n), flags=cv2.INTER_NEAREST,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out.astype(bool) if img.dtype == bool else out


def _centred_crops(H, M, center_rc, size: int, rotation: float):
    if rotation:
        big = int(math.ceil(size * math.sqrt(2.0))) + 2
        big += (big - size) % 2  # keep the centre pixel aligned after the final crop
        Hb = rotate_about_center(crop_centered(H, center_rc, big), rotation)
        Mb = rotate_about_center(crop_centered(M, center_rc, big), rotation)
        off = (big - size) // 2
        return Hb[off : off + size, off : off + size], Mb[off : off + size, off : off + size]
    return crop_centered(H, center_rc, size), crop_centered(M, center_rc, size)


def fuse_push_target(Hc: np.ndarray, Mc: np.ndarray, spec) -> np.ndarray:
    """eq. (1) on aligned crops: 1 obstacle, 0.5 target, 0 table (float32)."""
    V = np.where(Hc > spec.obstacle_min_height, np.float32(1.0), np.float32(0.0)).astype(np.float32)
    V[Mc] = 0.5
    return V


@lru_cache(maxsize=8)
def _centre_distance2(n: int, m: int) -> np.ndarray:
    """Squared pixel distance of every pixel of an n x m crop to pixel (n//2, n//2) (cached)."""
    c = n // 2
    rr, cc = np.ogrid[:n, :m]
    d2 = (rr - c) ** 2 + (cc - c) ** 2
    d2.setflags(write=False)
    return d2


def fuse_push_obstacle(Hc: np.ndarray, Mc: np.ndarray, target_height: float, radius_px: float, spec) -> np.ndarray:
    """eq. (2) on aligned crops centred on the target: 1 for pixels taller than
    target_height + finger_margin within radius_px of the centre pixel, 0.5 target, else 0."""
    disc = _centre_distance2(*Hc.shape[:2]) < radius_px**2
    V = ((Hc > target_height + spec.finger_margin) & disc).astype(np.float32)
    V[Mc] = 0.5
    return V


def average_pool(V: np.ndarray, k: int) -> np.ndarray:
    """k x k average pooling with stride k (sides must be multiples of k)."""
    if k == 1:
        return V.astype(np.float32, copy=True)
    n, m = V.shape
    if V.dtype == np.float32 and k * k <= 64:
        # The sum of the k x k strided sub-images, then one division: what mean() computes,
        # without its generic reduction (V holds multiples of 0.5, so every partial sum is exact).
        s = np.array(V[0::k, 0::k], dtype=np.float32)
        for i in range(k):
            for j in range(k):
                if i or j:
                    s += V[i::k, j::k]
        return np.true_divide(s, k * k, out=s)
    return V.reshape(n // k, k, m // k, k).mean(axis=(1, 3), dtype=np.float32)


def visual_states(H: np.ndarray, M: np.ndarray, center_rc, target_height: float, radius_px: float,
                  spec) -> tuple[np.ndarray, np.ndarray]:
    """(V push-target, V push-obstacle) from one pair of crops: the two functions below."""
    Hc, Mc = _centred_crops(H, M, center_rc, spec.crop_px, 0.0)
    k = spec.crop_px // spec.pooled_px
    return (average_pool(fuse_push_target(Hc, Mc, spec), k),
            average_pool(fuse_push_obstacle(Hc, Mc, target_height, radius_px, spec), k))


def push_target_state(H: np.ndarray, M: np.ndarray, center_rc, spec, rotation: float = 0.0) -> np.ndarray:
    """V for push-target: pooled_px x pooled_px float32 (eq. 1)."""
    Hc, Mc = _centred_crops(H, M, center_rc, spec.crop_px, rotation)
    return average_pool(fuse_push_target(Hc, Mc, spec), spec.crop_px // spec.pooled_px)


def push_obstacle_state(
    H: np.ndarray, M: np.ndarray, center_rc, target_height: float, radius_px: float, spec, rotation: float = 0.0
) -> np.ndarray:
    """V for push-obstacle: pooled_px x pooled_px float32 (eq. 2)."""
    Hc, Mc = _centred_crops(H, M, center_rc, spec.crop_px, rotation)
    return average_pool(fuse_push_obstacle(Hc, Mc, target_height, radius_px, spec), spec.crop_px // spec.pooled_px)
