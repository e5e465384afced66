"""A D415-like depth noise model for the twin's rendered depth images.

Applied in this order to a depth image (metres along the optical axis, 0 = no reading), at
``scale`` times the nominal strengths (scale 0: the exact image, untouched):

1. **Stereo shadow.** The D415 measures depth from the left imager; background the right
   imager cannot see beside a nearer edge (the disparity step d_near - d_far wide, ~2-5 px at
   the wrist camera's 0.66 m) has no reading. A geometric effect: whole whenever scale > 0.
2. **Axial noise** in disparity: d = f B / z gets Gaussian noise of SIGMA_DISPARITY_PX (at the
   D415's own 1280 x 720 depth resolution, f = D415_FOCAL_PX, B = D415_BASELINE_M), so the depth
   error grows with the square of the distance: sigma(z) = RMS_AT_1M z^2, 2 mm at 1 m (0.9 mm
   at the wrist camera's 0.66 m). Intel's figure, 0.08 px subpixel RMS, gives 1.45 mm; 2 mm is
   what D415s typically show on matt table-top objects.
3. **Edge holes and flying pixels.** At depth edges (more than EDGE_JUMP_M between a pixel and
   its 3 x 3 neighbours) a pixel reads nothing with probability EDGE_HOLE_P, else with
   probability FLYING_P a depth mixed between the edge's two sides (a uniform weight).
4. **Dark surfaces.** Where the colour image is darker than DARK_LUMA, clustered holes (4 px
   blobs), up to DARK_HOLE_P at black.
5. **Quantisation**: disparity to 1/32 px (the D4 vision processor's sub-pixel step), then
   depth to the 1 mm depth unit (the D415's default) that its z16 stream stores.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

D415_BASELINE_M = 0.055
D415_FOCAL_PX = 640.0 / math.tan(math.radians(65.0 / 2))  # ~1005 px: 65 deg across 1280 px
RMS_AT_1M = 0.002  # m: sigma(z) = RMS_AT_1M * z^2 (z in m)
SIGMA_DISPARITY_PX = RMS_AT_1M * D415_FOCAL_PX * D415_BASELINE_M  # ~0.11 px
DISPARITY_STEP_PX = 1.0 / 32.0
DEPTH_UNIT_M = 0.001
EDGE_JUMP_M = 0.004
EDGE_HOLE_P = 0.25
FLYING_P = 0.25
DARK_LUMA = 0.12  # of 1 (Rec. 601 luma of the colour image)
DARK_HOLE_P = 0.5
_BLOB_PX = 4
_MAX_SHADOW_PX = 16


@dataclass(frozen=True)
class DepthNoise:
    """The model at ``scale`` (>= 0) times its nominal strengths."""

    scale: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.scale) and 0.0 <= self.scale <= 100.0):
            raise ValueError(f"DepthNoise.scale must be in [0, 100], got {self.scale!r}")

    def apply(self, depth: np.ndarray, color: np.ndarray, fx: float, rng: np.random.Generator) -> np.ndarray:
        """A noisy copy of ``depth`` (float32 H x W, m); ``color`` (H x W x 3 uint8) is the same
        view's colour image, ``fx`` the image's focal length (px)."""
        z = np.asarray(depth, dtype=np.float32).copy()
        valid = z > 0
        k = self.scale
        if k == 0:
            return z
        shadow = stereo_shadow(z, fx)
        edges = depth_edges(z)
        # Disparity noise at the D415's own resolution: the same metric error whatever this
        # image's size.
        fb = np.float32(D415_FOCAL_PX * D415_BASELINE_M)
        disp = np.where(valid, fb / np.where(valid, z, 1.0), 0.0).astype(np.float32)
        disp += rng.normal(0.0, SIGMA_DISPARITY_PX * k, disp.shape).astype(np.float32)
        noisy = np.where(valid & (disp > 1e-3), fb / np.maximum(disp, 1e-3), 0.0).astype(np.float32)
        # Edges: holes, else flying pixels between the 3 x 3 neighbourhood's near and far.
        u = rng.random(z.shape, dtype=np.float32)
        holes = edges & (u < min(1.0, EDGE_HOLE_P * k))
        fly = edges & ~holes & (u < min(1.0, (EDGE_HOLE_P + FLYING_P) * k))
        if fly.any():
            near, far = _near_far(z)
            a = rng.random(int(fly.sum()), dtype=np.float32)
            noisy[fly] = a * near[fly] + (1 - a) * far[fly]
        noisy[holes | shadow] = 0.0
        noisy[_dark_holes(color, k, rng, z.shape)] = 0.0
        return quantise(noisy, noisy > 0)


def quantise(z: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Disparity to DISPARITY_STEP_PX, then depth to DEPTH_UNIT_M (0 stays 0)."""
    fb = D415_FOCAL_PX * D415_BASELINE_M
    disp = np.where(valid, fb / np.where(valid, z, 1.0), 0.0)
    disp = np.round(disp / DISPARITY_STEP_PX) * DISPARITY_STEP_PX
    out = np.where(valid & (disp > 0), fb / np.where(disp > 0, disp, 1.0), 0.0)
    return (np.round(out / DEPTH_UNIT_M) * DEPTH_UNIT_M).astype(np.float32)


def _near_far(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The nearest and farthest valid depth in each pixel's 3 x 3 neighbourhood."""
    big = np.float32(1e6)
    zz = np.where(z > 0, z, big)
    near = cv2.erode(zz, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_REPLICATE)
    far = cv2.dilate(np.where(z > 0, z, 0).astype(np.float32), np.ones((3, 3), np.uint8),
                     borderType=cv2.BORDER_REPLICATE)
    near = np.where(near >= big, z, near)
    return near, far


def depth_edges(z: np.ndarray) -> np.ndarray:
    """Pixels with a valid reading whose 3 x 3 neighbourhood spans more than EDGE_JUMP_M."""
    near, far = _near_far(z)
    return (z > 0) & (far - near > EDGE_JUMP_M)


def stereo_shadow(z: np.ndarray, fx: float) -> np.ndarray:
    """Pixels the right imager (B to the image's +x) cannot see: a pixel u is hidden when a
    nearer pixel u + k stands k px or more higher in disparity (f B / z, this image's f)."""
    fb = np.float32(fx * D415_BASELINE_M)
    valid = z > 0
    disp = np.where(valid, fb / np.where(valid, z, 1.0), 0.0).astype(np.float32)
    span = float(disp.max() - disp[valid].min()) if valid.any() else 0.0
    out = np.zeros(z.shape, bool)
    for k in range(1, min(_MAX_SHADOW_PX, int(math.ceil(span))) + 1):
        out[:, :-k] |= disp[:, k:] - disp[:, :-k] >= k
    return out & valid


def _dark_holes(color: np.ndarray, k: float, rng: np.random.Generator, shape) -> np.ndarray:
    c = np.asarray(color, dtype=np.float32) / 255.0
    luma = 0.299 * c[..., 0] + 0.587 * c[..., 1] + 0.114 * c[..., 2]
    p = np.clip((DARK_LUMA - luma) / DARK_LUMA, 0.0, 1.0) * min(1.0, DARK_HOLE_P * k)
    if not p.any():
        return np.zeros(shape, bool)
    h, w = shape
    coarse = rng.random(((h + _BLOB_PX - 1) // _BLOB_PX, (w + _BLOB_PX - 1) // _BLOB_PX), dtype=np.float32)
    blobs = np.repeat(np.repeat(coarse, _BLOB_PX, axis=0), _BLOB_PX, axis=1)[:h, :w]
    return blobs < p
