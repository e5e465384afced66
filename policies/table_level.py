"""The table as the camera sees it: a plane fitted to the measured table cells of a heightmap.

A calibration within its bounds (2 mm, 0.3 deg) or a camera that has settled a little puts the
table 1-4 mm above or below the level the calibration promises, or tilts it. The features
call anything above ``obstacle_min_height`` (2 mm) an obstacle, and the push-target start
search needs a finger patch that sees only table: a table seen 2 mm high is then obstacle
everywhere, no push-target has a start, and the episode runs out of actions doing nothing.

``fit_table_plane`` fits z = a x + b y + c (table frame, metres) to the measured cells on the
table surface within ``LEVEL_BAND`` of the believed level (the table, not the objects on it),
robustly (least squares, then twice again on the cells within 3 robust sigmas, at least
``MIN_RESIDUAL``), on every ``STRIDE``-th row and column of the table. ``TableLevel.applied`` says whether
the heights are to be corrected: only when the plane leaves the believed level by more than
``LEVEL_TOLERANCE`` somewhere on the table, so a calibration that is right leaves every height
exactly as it was. A fit on too few cells (``MIN_FRACTION`` of the table: a cluttered table,
a bad frame) or one further off than ``LEVEL_MAX`` is not applied either: that is no longer
the calibration's small error, and the features say so as they are.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from policies.grid import TableGrid

__all__ = ["TableLevel", "fit_table_plane", "plane_heights", "LEVEL_BAND", "LEVEL_TOLERANCE", "LEVEL_MAX",
           "SPECK_WARN"]

LEVEL_BAND = 0.006  # m: measured table cells within this of the believed level take part
LEVEL_TOLERANCE = 0.0005  # m: a plane within this of the believed level everywhere is left alone
LEVEL_MAX = 0.006  # m: a plane further off than this somewhere on the table is not corrected
MIN_FRACTION = 0.2  # of the table's cells (sampled) that must take part
MIN_RESIDUAL = 0.0005  # m: the inlier band never narrows below this
STRIDE = 5  # every STRIDE-th row and column is sampled
SPECK_WARN = 0.07  # share of the table's cells above the obstacle level past which the depth is too noisy


@dataclass(frozen=True)
class TableLevel:
    a: float  # dz/dx
    b: float  # dz/dy
    c: float  # z at the table centre (m)
    max_offset: float  # the plane's largest |z| over the table surface (m)
    cells: int  # sampled cells in the final fit
    applied: bool  # whether the heights were corrected by the plane
    noise_m: float = 0.0  # robust sigma of the final fit's residuals (m): the depth noise on the table
    speck_fraction: float = 0.0  # share of the sampled cells near the table more than speck_height above the plane
    speck_height: float = 0.002  # m: what a speck is counted against (the features' obstacle_min_height)

    def noise_problem(self) -> str:
        """One line for the person when noise specks on the bare table read as obstacles in
        more than SPECK_WARN of its cells ("" when they do not). The push-target start search
        wants a finger patch of bare table, so specks that dense leave it no start in any
        direction, and the agent asks for refused pushes until the step limit."""
        if self.speck_fraction <= SPECK_WARN:
            return ""
        return (f"the depth image is too noisy: {self.speck_fraction:.1%} of the table's cells read more than "
                f"obstacle_min_height = {self.speck_height * 1000:.0f} mm above it (noise {self.noise_m * 1000:.1f} mm); "
                f"noise specks look like obstacles, so pushes find no free start. Check the camera (lens, exposure, "
                f"distance: the D415's depth error grows with the square of the range)")

    def to_dict(self) -> dict:
        return {"slope_x": self.a, "slope_y": self.b, "offset_m": self.c, "max_offset_m": self.max_offset,
                "cells": self.cells, "applied": self.applied, "noise_m": self.noise_m,
                "speck_fraction": self.speck_fraction, "speck_height_m": self.speck_height}


@lru_cache(maxsize=8)
def _samples(grid: TableGrid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(flat cell indices, x, y) of the table's cells sampled every STRIDE rows and columns."""
    table = grid.table_mask()
    rows = np.flatnonzero(table.any(axis=1))[::STRIDE]
    cols = np.flatnonzero(table.any(axis=0))[::STRIDE]
    rr, cc = np.meshgrid(rows, cols, indexing="ij")
    on = table[rr, cc]
    idx = (rr[on] * grid.cols + cc[on]).astype(np.int64)
    xy = grid.rc_to_xy(np.stack([rr[on], cc[on]], axis=1))
    out = (idx, xy[:, 0].copy(), xy[:, 1].copy())
    for a in out:
        a.setflags(write=False)  # cached: shared by every call
    return out


def _fit(x, y, z) -> np.ndarray:
    """Least-squares (a, b, c) of z = a x + b y + c (normal equations; x, y centred on the table)."""
    n = float(x.size)
    sx, sy = float(x.sum()), float(y.sum())
    M = np.array([[float(x @ x), float(x @ y), sx], [float(x @ y), float(y @ y), sy], [sx, sy, n]])
    v = np.array([float(x @ z), float(y @ z), float(z.sum())])
    return np.linalg.solve(M, v)


def fit_table_plane(hmax: np.ndarray, grid: TableGrid, speck_height: float = 0.002) -> TableLevel | None:
    """The table plane of a raw heightmap (rows x cols, or flat; unmeasured cells -inf or NaN),
    or None when too few table cells were measured near the believed level."""
    idx, xs, ys = _samples(grid)
    n_table = idx.size
    z = np.asarray(hmax).reshape(-1)[idx].astype(np.float64)
    near = np.abs(z) <= LEVEL_BAND  # False for -inf and NaN
    if n_table == 0 or near.sum() < MIN_FRACTION * n_table:
        return None
    x, y, z = xs[near], ys[near], z[near]
    keep = np.ones(z.size, dtype=bool)
    sigma = 0.0
    for _ in range(3):
        if keep.sum() < 3:
            return None
        try:
            coef = _fit(x[keep], y[keep], z[keep])
        except np.linalg.LinAlgError:
            return None
        r = z - (coef[0] * x + coef[1] * y + coef[2])
        rk = r[keep]
        sigma = 1.4826 * float(np.median(np.abs(rk - np.median(rk))))
        keep = np.abs(r) <= max(3.0 * sigma, MIN_RESIDUAL)
    a, b, c = (float(v) for v in coef)
    hx, hy = 0.5 * grid.size_x, 0.5 * grid.size_y
    max_offset = abs(c) + abs(a) * hx + abs(b) * hy
    applied = LEVEL_TOLERANCE < max_offset <= LEVEL_MAX and int(keep.sum()) >= MIN_FRACTION * n_table
    specks = float(np.count_nonzero(r > speck_height)) / float(z.size)
    return TableLevel(a, b, c, float(max_offset), int(keep.sum()), bool(applied), sigma, specks, float(speck_height))


def plane_heights(level: TableLevel, grid: TableGrid) -> np.ndarray:
    """The fitted plane's height at every cell centre (rows x cols, float32)."""
    X, Y = grid.cell_centres()
    return (level.a * X + level.b * Y + level.c).astype(np.float32)
