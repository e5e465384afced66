"""Pictures for people: heightmaps, visual states and the push drawn on the scene (Fig. 3 style:
yellow square at p1, green circle at p2, blue arrow along the push)."""

from __future__ import annotations

import cv2
import numpy as np


def heightmap_image(H: np.ndarray, max_height: float = 0.05) -> np.ndarray:
    g = np.clip(H / max_height, 0, 1)
    img = cv2.applyColorMap((g * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def depth_image(depth: np.ndarray) -> np.ndarray:
    valid = depth > 0
    if not valid.any():
        return np.zeros((*depth.shape, 3), np.uint8)
    lo, hi = np.percentile(depth[valid], [1, 99])
    g = np.clip((depth - lo) / max(hi - lo, 1e-6), 0, 1)
    img = cv2.applyColorMap((255 - g * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    img[~valid] = 0
    return img


def state_image(V: np.ndarray, scale: int = 2) -> np.ndarray:
    g = (np.clip(V, 0, 1) * 255).astype(np.uint8)
    g = cv2.resize(g, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    return np.repeat(g[..., None], 3, axis=2)


def push_image(obs, push=None, title: str = "", base: np.ndarray | None = None) -> np.ndarray:
    """The scene seen from above (ortho colour, else heightmap) with the push drawn on it."""
    if base is None:
        base = obs.color if getattr(obs, "color", None) is not None else heightmap_image(obs.H)
    img = np.ascontiguousarray(base.copy())
    g = obs.grid
    # Target outline.
    if obs.target_hull is not None and len(obs.target_hull):
        rc = g.xy_to_rc(np.asarray(obs.target_hull))
        pts = np.stack([rc[:, 1], rc[:, 0]], axis=1).astype(np.int32)
        cv2.polylines(img, [pts], True, (255, 60, 60), 1)
    if push is not None and hasattr(push, "segments"):
        for seg in push.segments:
            rc = g.xy_to_rc(seg[:, :2])
            pts = [(int(c), int(r)) for r, c in rc]
            for a, b in zip(pts[:-1], pts[1:]):
                cv2.arrowedLine(img, a, b, (40, 90, 255), 2, tipLength=0.15)
            p1, p2 = pts[0], pts[-1]
            cv2.rectangle(img, (p1[0] - 5, p1[1] - 5), (p1[0] + 5, p1[1] + 5), (255, 220, 0), 2)
            cv2.circle(img, p2, 6, (0, 200, 0), 2)
    for i, line in enumerate(title.splitlines()):
        y = 16 + 16 * i
        cv2.putText(img, line, (6, y), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 2, cv2.LINE_AA)
        cv2.putText(img, line, (6, y), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return img
