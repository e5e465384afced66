"""Several depth frames of a still scene merged into one: the per-pixel median.

A D415's depth noise (axial noise, flying pixels at edges, speckle holes) is independent from
frame to frame, while the scene between two pushes does not move. The median of N frames keeps
edges (it is not a blur), removes flying pixels that show in fewer than half of the frames, and
cuts the axial noise by about sqrt(2N/pi). A pixel reads nothing when fewer than half of the
frames have a reading there. The colour, intrinsics and pose are the last frame's.

Frames that agree exactly (a noise-free twin) give exactly that frame's depth.
"""

from __future__ import annotations

import numpy as np

from hardware.types import RGBDFrame


def median_frame(frames: list[RGBDFrame]) -> RGBDFrame:
    if not frames:
        raise ValueError("median_frame needs at least one frame")
    last = frames[-1]
    if len(frames) == 1:
        return last
    shapes = {f.depth.shape for f in frames}
    if len(shapes) != 1:
        raise ValueError(f"median_frame: depth images of different sizes {sorted(shapes)}")
    d = np.stack([f.depth for f in frames])
    valid = d > 0
    n = valid.sum(axis=0)
    # The median of each pixel's readings: sorted with the missing ones last, the middle one
    # (or the mean of the middle two).
    s = np.sort(np.where(valid, d, np.inf), axis=0)
    lo = np.take_along_axis(s, np.maximum(n - 1, 0)[None] // 2, axis=0)[0]
    hi = np.take_along_axis(s, np.maximum(n // 2, 0)[None].clip(max=len(frames) - 1), axis=0)[0]
    med = np.where(n % 2 == 1, lo, (lo + hi) * np.float32(0.5))
    keep = n * 2 >= len(frames)
    depth = np.where(keep & np.isfinite(med), med, 0.0).astype(np.float32)
    return RGBDFrame(last.color, depth, last.intrinsics, last.timestamp, last.T_base_camera)
