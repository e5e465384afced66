"""Visual singulation check: is every obstacle farther than d_sing from the target?

The paper's simulation measures bounding box to bounding box; on the robot only the images are
available, so this measures edge to edge on the grid: the distance from each obstacle cell
(H > obstacle_min_height, outside the target mask, on the table) to the nearest target-mask cell,
between cell centres, minus one cell (both boundary cells lie partly inside their objects, so
centre-to-centre overstates the gap by about one cell). Obstacle specks smaller than
spec.singulation_min_obstacle_pixels cells (depth noise) are ignored.
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np

__all__ = ["Singulation", "visual_singulated", "obstacle_distance_map"]


class Singulation(NamedTuple):
    singulated: bool
    min_distance: float  # metres, edge to edge; inf when there are no obstacles


def obstacle_distance_map(M: np.ndarray, pixel_size: float) -> np.ndarray:
    """Distance (m) of every cell to the nearest target cell, edge to edge (0 on and next to it)."""
    dt = cv2.distanceTransform((~M).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.maximum(dt - 1.0, 0.0) * pixel_size


def visual_singulated(obs, d_sing: float | None = None) -> Singulation:
    """(singulated, min_distance): no obstacle cell within d_sing (default obs.spec.d_sing) of
    the target mask."""
    if d_sing is None:
        d_sing = obs.spec.d_sing
    obstacles = (obs.H > obs.spec.obstacle_min_height) & ~obs.M & obs.grid.table_mask()
    n_min = int(obs.spec.singulation_min_obstacle_pixels)
    if n_min > 1 and obstacles.any():
        # depth speckle (a few cells) is not an object; the smallest real one covers hundreds
        n, labels, stats, _ = cv2.connectedComponentsWithStats(obstacles.view(np.uint8), connectivity=8)
        small = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] < n_min)
        small = small[small > 0]
        if small.size:
            obstacles &= ~np.isin(labels, small)
    if not obstacles.any():
        return Singulation(True, float("inf"))
    dist = obstacle_distance_map(obs.M, obs.grid.pixel_size)
    dmin = float(dist[obstacles].min())
    return Singulation(dmin > d_sing, dmin)
