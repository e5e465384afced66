"""Table-frame heightmap H and orthographic colour image from one RGB-D frame.

Every valid depth pixel is back-projected (OpenCV pinhole, depth = z in metres, 0 = no reading),
moved to the table frame with T_table_camera, and splatted into a ``TableGrid`` cell, keeping
the highest point per cell (the top surface, as a downward camera sees it). The colour of that
highest point becomes the cell's colour.

Missing data: a cell that received no point (missing depth, a sparse pixel footprint, or an
occlusion shadow behind a tall object seen at a slant) first takes the height and colour of the
nearest cell that did receive one, so a hole inside an object stays object and a hole in bare
table stays table. That guess is then checked against the depth image (free-space carving):
the guessed surface point is projected into the camera, and if every reading within a pixel of
it lies more than ``spec.carve_tolerance`` beyond it, the camera saw past it and nothing is
there at that height; the cell then takes the height of the nearest measured table-level cell
and black for colour (never seen). This removes the fake obstacle band that nearest filling
would put into an occlusion shadow (e.g. right behind the target, where it would spoil
singulation), while dropouts inside objects, where the camera has no reading or sees the
object itself, keep the object's height. ``project_rgbd`` also returns which cells were
measured and how many were carved.

Cells whose centre is off the table surface are 0 (height) and black (colour): the features see
the table surface only. Heights below the table are clipped to 0; points more than
``spec.max_point_height`` above it (the arm, the tool) are ignored.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from policies.grid import TableGrid
from policies.table_level import TableLevel, fit_table_plane, plane_heights

__all__ = ["HeightmapResult", "heightmap_from_rgbd", "project_rgbd", "fill_holes_nearest", "nearest_observed"]


@dataclass(frozen=True)
class HeightmapResult:
    H: np.ndarray  # rows x cols float32, metres above the table
    color: np.ndarray  # rows x cols x 3 uint8 RGB
    observed: np.ndarray  # rows x cols bool: table cell that received at least one depth point
    points: int  # depth points that landed in the grid
    table_cells: int  # cells on the table surface
    carved: int = 0  # hole cells lowered to table level by the free-space check
    level: TableLevel | None = None  # the table plane as seen (policies.table_level), None: not fitted

    @property
    def hole_fraction(self) -> float:
        """Fraction of the table cells that were filled from neighbours."""
        return float(1.0 - self.observed.sum() / self.table_cells) if self.table_cells else 1.0


def nearest_observed(observed: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Flat index of the nearest observed cell (L2, as cv2's distance transform finds it) of
    each unobserved cell in ``targets`` (flat indices); ``observed`` must have one."""
    _, labels = cv2.distanceTransformWithLabels((~observed).view(np.uint8), cv2.DIST_L2, 3,
                                                labelType=cv2.DIST_LABEL_PIXEL)
    flat_obs = np.flatnonzero(observed)
    lab = labels.reshape(-1)
    k = flat_obs.size
    # OpenCV numbers the observed (zero) cells 1, 2, ... in raster order (the tests check
    # that it still does), so label L is flat_obs[L - 1]; otherwise build the table.
    if not (lab[flat_obs[0]] == 1 and lab[flat_obs[k // 2]] == k // 2 + 1 and lab[flat_obs[-1]] == k):
        lut = np.zeros(int(labels.max()) + 1, dtype=np.int64)
        lut[lab[flat_obs]] = flat_obs
        return lut[lab[targets]]
    return flat_obs[lab[targets] - 1]


def fill_holes_nearest(observed: np.ndarray, *images: np.ndarray) -> tuple[np.ndarray, ...]:
    """Copy into every unobserved cell the value of the nearest observed cell (L2), for each
    image (2-D, or rows x cols x 3 uint8). Images are returned filled (copies)."""
    if observed.all() or not observed.any():
        return tuple(np.array(im, copy=True) for im in images)
    hole_idx = np.flatnonzero(~observed)
    src = nearest_observed(observed, hole_idx)
    out = []
    for im in images:
        im = np.array(im, copy=True)
        if im.ndim == 3 and im.dtype == np.uint8 and im.shape[2] == 3:
            flat = im.reshape(-1, 3).view("V3").reshape(-1)
        else:
            flat = im.reshape(observed.size, -1) if im.ndim == 3 else im.reshape(-1)
        flat[hole_idx] = flat[src]
        out.append(im)
    return tuple(out)


def _splat_kernel(depth, xrow, yrow, A, cols, rows, z_max, hmax, top):
    """The per-pixel pass (compiled by numba, see _splat): every pixel's camera-frame point
    d * (x, y, 1) mapped by the float32 affine A to (continuous column, continuous row,
    height); a pixel is kept when 0 < d < inf, 0 <= column < cols, 0 <= row < rows and
    height <= z_max. ``hmax[cell]`` becomes the highest height of the cell's points (it starts
    at -inf) and ``top[cell]`` the pixel (flat index) of that highest point, the last of
    equal ones. Returns how many pixels were kept.

    float32 throughout, each row of A from its last column in, a0 * x + (a1 * y + (a2 * z +
    a3)), compiled with multiply-adds fused where the CPU has them: the numbers of
    cv2.transform on the float32 points (tests/test_features.py compares them)."""
    h, w = depth.shape
    n = 0
    colmax, rowmax = np.float32(cols), np.float32(rows)
    a00, a01, a02, a03 = A[0, 0], A[0, 1], A[0, 2], A[0, 3]
    a10, a11, a12, a13 = A[1, 0], A[1, 1], A[1, 2], A[1, 3]
    a20, a21, a22, a23 = A[2, 0], A[2, 1], A[2, 2], A[2, 3]
    inf = np.float32(np.inf)
    for r in range(h):
        y = yrow[r]
        for c in range(w):
            d = depth[r, c]
            px = xrow[c] * d
            py = y * d
            q0 = a00 * px + (a01 * py + (a02 * d + a03))
            q1 = a10 * px + (a11 * py + (a12 * d + a13))
            q2 = a20 * px + (a21 * py + (a22 * d + a23))
            if (d > 0) & (d < inf) & (q0 >= 0) & (q0 < colmax) & (q1 >= 0) & (q1 < rowmax) & (q2 <= z_max):
                cell = np.int32(q1) * cols + np.int32(q0)
                n += 1
                if q2 >= hmax[cell]:
                    hmax[cell] = q2
                    top[cell] = r * w + c
    return n


_BUFFERS = threading.local()


@lru_cache(maxsize=1)
def _compiled_splat():
    """_splat_kernel compiled by numba (once per process; numba caches the machine code on
    disk beside this file, so later processes load it)."""
    import numba

    return numba.njit(cache=True, nogil=True, fastmath={"contract"})(_splat_kernel)


def _splat(depth: np.ndarray, K, A: np.ndarray, grid: TableGrid, z_max: float) -> tuple[np.ndarray, np.ndarray, int]:
    """(hmax per cell, flat float32, -inf where no point landed; top pixel per cell, flat
    int32, -1 where none; points kept) of a float32 depth image, see _splat_kernel. hmax and
    top are this thread's buffers, overwritten by its next call (fresh arrays of this size
    cost more in page faults than the pass writes into them)."""
    h, w = depth.shape
    u = (np.arange(w, dtype=np.float32) - np.float32(K.cx)) / np.float32(K.fx)
    v = (np.arange(h, dtype=np.float32) - np.float32(K.cy)) / np.float32(K.fy)
    n_cells = grid.rows * grid.cols
    bufs = getattr(_BUFFERS, "splat", None)
    if bufs is None or bufs[0].size != n_cells:
        bufs = _BUFFERS.splat = (np.empty(n_cells, np.float32), np.empty(n_cells, np.int32))
    hmax, top = bufs
    hmax.fill(-np.inf)
    top.fill(-1)
    n = _compiled_splat()(depth, u, v, A.astype(np.float32), np.int32(grid.cols), np.int32(grid.rows),
                          np.float32(z_max), hmax, top)
    return hmax, top, int(n)


def project_rgbd(frame, T_table_camera: np.ndarray, grid: TableGrid, spec, *, colors: str = "all",
                 level_table: bool = True) -> HeightmapResult:
    """Splat an RGB-D frame into ``grid``. See the module docstring for the rules.

    ``level_table``: fit the table plane to the measured table cells and, where it leaves the
    believed level by more than policies.table_level.LEVEL_TOLERANCE (a calibration a few
    millimetres or tenths of a degree off), measure every height from it instead.

    ``colors="above"``: the colour only of the cells whose height ends above
    ``spec.obstacle_min_height`` (the cells the target mask reads: the same colours there),
    black elsewhere (fewer cells to gather on a scene of a few boxes)."""
    if colors not in ("all", "above"):
        raise ValueError(f"project_rgbd: colors must be 'all' or 'above', got {colors!r}")
    depth = np.asarray(frame.depth)
    h, w = depth.shape
    K = frame.intrinsics
    if (K.width, K.height) != (w, h):
        K = K.scaled(w, h)
    T = np.asarray(T_table_camera, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"T_table_camera must be 4x4, got {T.shape}")
    # One compiled pass over the pixels: each camera-frame point d * (x, y, 1) goes by one
    # affine map straight to (continuous column, continuous row, height) on the grid, and
    # each cell keeps its highest point and that point's pixel.
    if depth.dtype != np.float32:
        depth = depth.astype(np.float32)
    ps = grid.pixel_size
    R, t = T[:3, :3], T[:3, 3]
    A = np.empty((3, 4))
    A[0, :3], A[0, 3] = R[0] / ps, (t[0] - grid.x_min) / ps
    A[1, :3], A[1, 3] = -R[1] / ps, (grid.y_max - t[1]) / ps
    A[2, :3], A[2, 3] = R[2], t[2]
    hmax, top, points = _splat(np.ascontiguousarray(depth), K, A, grid, spec.max_point_height)

    n_cells = grid.rows * grid.cols
    level = fit_table_plane(hmax, grid, spec.obstacle_min_height) if level_table else None
    plane = None
    if level is not None and level.applied:
        plane = plane_heights(level, grid).reshape(-1)
        hmax -= plane  # unmeasured cells stay -inf; each cell keeps its highest point
    # the colour of each cell's highest point (ties: the last of them), gathered as 3-byte items
    rgb = np.ascontiguousarray(frame.color, dtype=np.uint8)
    col_flat = np.zeros(n_cells, dtype=np.uint32)
    # "above": a cell ends above the table level exactly when its highest point is above it
    # (hole cells take a measured cell's height and colour, carved ones neither colour nor height)
    cells = np.flatnonzero(hmax > np.float32(spec.obstacle_min_height) if colors == "above" else top >= 0)
    pix = rgb.reshape(-1, 3).view("V3").reshape(-1)[top[cells]]
    col_flat.view(np.uint8).reshape(n_cells, 4)[cells, :3] = pix.view(np.uint8).reshape(-1, 3)

    observed = np.isfinite(hmax).reshape(grid.shape)
    H = np.where(observed.ravel(), hmax, 0.0).astype(np.float32).reshape(grid.shape)
    table = grid.table_mask()
    # Holes take the height and colour (as RGBA words) of their nearest measured cell.
    hole_idx = np.flatnonzero(~observed)
    Hn, Cw = H.copy(), col_flat.copy()
    if 0 < hole_idx.size < observed.size:
        src = nearest_observed(observed, hole_idx)
        Hn.reshape(-1)[hole_idx] = H.reshape(-1)[src]
        Cw[hole_idx] = col_flat[src]
    guesses = hole_idx[table.reshape(-1)[hole_idx] & (Hn.reshape(-1)[hole_idx] > spec.obstacle_min_height)]
    carved = _seen_through(Hn, guesses, depth, K, T, grid, spec, plane)
    n_carved = int(carved.size)
    if n_carved:
        low = observed & (H <= spec.obstacle_min_height)
        Hn.reshape(-1)[carved] = H.reshape(-1)[nearest_observed(low, carved)] if low.any() else 0.0
        # The camera never saw these cells: their colour is unknown. Black matches no target
        # colour, so a target's colour cannot leak into its own shadow.
        Cw[carved] = 0
    H = Hn
    C = cv2.cvtColor(Cw.view(np.uint8).reshape(grid.rows, grid.cols, 4), cv2.COLOR_RGBA2RGB)

    np.maximum(H, 0.0, out=H)
    _zero_off_table(grid, H, C)
    return HeightmapResult(H=H, color=C, observed=observed & table, points=points,
                           table_cells=int(table.sum()), carved=n_carved, level=level)


@lru_cache(maxsize=16)
def _table_box(grid: TableGrid) -> tuple[slice, slice] | None:
    """(rows, cols) of the table cells when the table mask is that rectangle of the grid (a
    table centred on the grid always is), else None."""
    table = grid.table_mask()
    rows, cols = np.flatnonzero(table.any(axis=1)), np.flatnonzero(table.any(axis=0))
    if rows.size == 0:
        return None
    box = (slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1))
    return box if table[box].all() and int(table.sum()) == table[box].size else None


def _zero_off_table(grid: TableGrid, *images: np.ndarray) -> None:
    """Set every off-table cell of each image to 0 (the margin around the table's box)."""
    box = _table_box(grid)
    for im in images:
        if box is None:
            im[~grid.table_mask()] = 0
            continue
        rows, cols = box
        im[: rows.start] = 0
        im[rows.stop :] = 0
        im[:, : cols.start] = 0
        im[:, cols.stop :] = 0


def _seen_through(Hn, guesses: np.ndarray, depth, K, T_table_camera, grid: TableGrid, spec,
                  plane: np.ndarray | None = None) -> np.ndarray:
    """The hole cells (flat indices, raster order) among ``guesses`` (flat indices of filled
    hole cells above the table level, raster order) whose filled-in surface point the camera
    demonstrably saw past. ``plane``: the fitted table plane (flat) the heights are measured
    from, if any (the points go back to the frame the camera pose is given in)."""
    if guesses.size == 0:
        return guesses
    rr, cc = np.divmod(guesses, grid.cols)
    xy = grid.rc_to_xy(np.stack([rr, cc], axis=1))
    z = Hn[rr, cc] if plane is None else Hn[rr, cc] + plane[guesses]
    P = np.column_stack([xy, z])
    T_ct = np.linalg.inv(T_table_camera)
    Pc = P @ T_ct[:3, :3].T + T_ct[:3, 3]
    z = Pc[:, 2]
    ok = z > 1e-6
    u = np.rint(K.fx * Pc[:, 0] / np.where(ok, z, 1.0) + K.cx).astype(np.int64)
    v = np.rint(K.fy * Pc[:, 1] / np.where(ok, z, 1.0) + K.cy).astype(np.int64)
    h, w = depth.shape
    ok &= (u >= 0) & (u < w) & (v >= 0) & (v < h)
    # The nearest reading within +-1 pixel must lie beyond the guess: a single pixel is not
    # enough at an object's edge, where rounding can land just past it. Missing readings
    # neither refute nor confirm (treated as infinitely far, and all-missing is no evidence).
    # Only the 3 x 3 pixels around each guess are read (the image's edge pixels repeated).
    far = np.float32(1e6)
    i = np.flatnonzero(ok)
    off = np.array([-1, 0, 1])
    vv = np.clip(v[i, None, None] + off[None, :, None], 0, h - 1)
    uu = np.clip(u[i, None, None] + off[None, None, :], 0, w - 1)
    near = depth[vv, uu]
    near = np.where((near > 0) & (near < np.inf), near, far).astype(np.float32)
    d = np.full_like(z, far)
    d[i] = near.reshape(len(i), 9).min(axis=1)
    ok &= d < far
    through = ok & (d > z + spec.carve_tolerance)
    return guesses[through]


def heightmap_from_rgbd(frame, T_table_camera: np.ndarray, grid: TableGrid, spec, *,
                        colors: str = "all", level_table: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(H float32 rows x cols, metres above the table; colour uint8 rows x cols x 3 RGB).

    ``frame`` is a hardware.types.RGBDFrame; ``T_table_camera`` the camera pose in the table
    frame (OpenCV camera axes); ``spec`` a FeatureSpec (uses max_point_height). ``colors``:
    see project_rgbd, as ``level_table``.
    """
    r = project_rgbd(frame, T_table_camera, grid, spec, colors=colors, level_table=level_table)
    return r.H, r.color
