"""An orthographic grid over the table frame: the pixel layout of H, M and the ortho colour.

Convention (chosen so an image of the grid reads like a top view with +x right, +y up):

* column index increases with +x,
* row index increases with -y (row 0 is the +y side of the table),
* cell (r, c) covers x in [x_min + c*ps, x_min + (c+1)*ps) and y in (y_max - (r+1)*ps, y_max - r*ps];
  its centre is at x_min + (c + 0.5)*ps, y_max - (r + 0.5)*ps.

A direction theta in the table frame (from +x toward +y) is (d_col, d_row) = (cos theta, -sin theta)
in the image.

The grid is centred on the table frame origin and covers the table plus ``margin`` on each side
(rounded up to whole cells).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@dataclass(frozen=True)
class TableGrid:
    pixel_size: float  # metres per cell
    size_x: float  # table surface, full extent along x
    size_y: float  # table surface, full extent along y
    margin: float = 0.02  # extra coverage beyond each table edge

    def __post_init__(self) -> None:
        if not (self.pixel_size > 0 and self.size_x > 0 and self.size_y > 0 and self.margin >= 0):
            raise ValueError(
                f"TableGrid needs pixel_size, size_x, size_y > 0 and margin >= 0, got {self}"
            )

    @classmethod
    def from_spec(cls, spec) -> "TableGrid":
        """Grid for a FeatureSpec (reads pixel_size, table_size_x, table_size_y, grid_margin)."""
        return cls(spec.pixel_size, spec.table_size_x, spec.table_size_y, spec.grid_margin)

    # -- size ---------------------------------------------------------------------------------
    @property
    def cols(self) -> int:
        return int(math.ceil((self.size_x + 2 * self.margin) / self.pixel_size - 1e-9))

    @property
    def rows(self) -> int:
        return int(math.ceil((self.size_y + 2 * self.margin) / self.pixel_size - 1e-9))

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols), the shape of H."""
        return (self.rows, self.cols)

    @property
    def x_min(self) -> float:
        return -0.5 * self.cols * self.pixel_size

    @property
    def x_max(self) -> float:
        return 0.5 * self.cols * self.pixel_size

    @property
    def y_min(self) -> float:
        return -0.5 * self.rows * self.pixel_size

    @property
    def y_max(self) -> float:
        return 0.5 * self.rows * self.pixel_size

    # -- conversions --------------------------------------------------------------------------
    def xy_to_rc_float(self, xy) -> np.ndarray:
        """Continuous (row, col) of table points (..., 2); integer values are cell corners,
        cell centres are at +0.5."""
        xy = np.asarray(xy, dtype=float)
        col = (xy[..., 0] - self.x_min) / self.pixel_size
        row = (self.y_max - xy[..., 1]) / self.pixel_size
        return np.stack([row, col], axis=-1)

    def xy_to_rc(self, xy) -> np.ndarray:
        """Integer (row, col) of the cell containing each table point (..., 2). May lie outside
        the grid; check with ``in_bounds``."""
        return np.floor(self.xy_to_rc_float(xy)).astype(np.int64)

    def rc_to_xy(self, rc) -> np.ndarray:
        """Table xy of cell centres for integer (or continuous centre-based) (row, col) (..., 2)."""
        rc = np.asarray(rc, dtype=float)
        x = self.x_min + (rc[..., 1] + 0.5) * self.pixel_size
        y = self.y_max - (rc[..., 0] + 0.5) * self.pixel_size
        return np.stack([x, y], axis=-1)

    def in_bounds(self, rc) -> np.ndarray:
        rc = np.asarray(rc)
        return (rc[..., 0] >= 0) & (rc[..., 0] < self.rows) & (rc[..., 1] >= 0) & (rc[..., 1] < self.cols)

    def on_table(self, xy, margin: float = 0.0) -> np.ndarray:
        """Whether table points lie on the table surface, at least ``margin`` inside its edges."""
        xy = np.asarray(xy, dtype=float)
        hx, hy = 0.5 * self.size_x - margin, 0.5 * self.size_y - margin
        return (np.abs(xy[..., 0]) <= hx) & (np.abs(xy[..., 1]) <= hy)

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(X, Y), each of ``shape``: the table xy of every cell centre."""
        xs = self.x_min + (np.arange(self.cols) + 0.5) * self.pixel_size
        ys = self.y_max - (np.arange(self.rows) + 0.5) * self.pixel_size
        return np.meshgrid(xs, ys)

    def table_mask(self) -> np.ndarray:
        """Bool image of ``shape``: True for cells whose centre lies on the table surface
        (cached, read-only)."""
        return _table_mask(self)

    def metres_to_px(self, distance: float) -> float:
        return distance / self.pixel_size

    def direction_rc(self, theta: float) -> np.ndarray:
        """Unit step (d_row, d_col) in the image for the table-frame direction theta."""
        return np.array([-math.sin(theta), math.cos(theta)])


@lru_cache(maxsize=16)
def _table_mask(grid: TableGrid) -> np.ndarray:
    X, Y = grid.cell_centres()
    m = (np.abs(X) <= 0.5 * grid.size_x) & (np.abs(Y) <= 0.5 * grid.size_y)
    m.setflags(write=False)
    return m
