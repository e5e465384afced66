"""The table plane: a camera pose believed a few millimetres or tenths of a degree off (within
the calibration's bounds) still gives table-level heights, a free finger map and true object
heights; a right pose leaves every height exactly as it was."""

from __future__ import annotations

import math

import numpy as np
import pytest

from policies.features import observe_rgbd
from policies.heightmap import project_rgbd
from policies.table_level import LEVEL_TOLERANCE, fit_table_plane
from tests.synthetic import Box, CameraSpec, default_spec, obstacle, rasterize, render_rgbd

SPEC = default_spec()
GRID = SPEC.grid()
CAMERA = CameraSpec(pos=(0.16, 0.12, 0.62), lookat=(0.0, 0.0, 0.0))
BOXES = [Box((0.03, 0.02), (0.025, 0.02, 0.015)), obstacle((-0.1, -0.05), (0.025, 0.015, 0.02)),
         obstacle((0.12, -0.1), (0.02, 0.02, 0.01), 0.4, 1)]


@pytest.fixture(scope="module")
def scene():
    # A renderer that fails here fails every test that uses the scene, never skips them.
    return render_rgbd(BOXES, CAMERA)


def _rot(axis, deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = math.radians(deg)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K
    T = np.eye(4)
    T[:3, :3] = R
    return T


def _believed(T, dz=0.0, tilt_deg=0.0, axis=(1.0, 0.4, 0.0)):
    """The camera pose the app believes: the true one moved dz up (the table then appears dz
    high) and rotated about an axis through the table centre."""
    shift = np.eye(4)
    shift[2, 3] = dz
    return _rot(axis, tilt_deg) @ shift @ T


def _inner(Ht):
    import cv2

    edges = cv2.dilate((cv2.Canny((Ht * 1000).astype(np.uint8), 1, 1) > 0).astype(np.uint8),
                       np.ones((9, 9), np.uint8)) > 0
    return GRID.table_mask() & ~edges


def test_right_pose_leaves_every_height_as_it_was(scene):
    frame, T = scene
    r = project_rgbd(frame, T, GRID, SPEC)
    assert r.level is not None and not r.level.applied and r.level.max_offset < LEVEL_TOLERANCE
    plain = project_rgbd(frame, T, GRID, SPEC, level_table=False)
    assert np.array_equal(r.H, plain.H) and np.array_equal(r.color, plain.color)


@pytest.mark.parametrize("dz,tilt", [(0.002, 0.0), (0.0025, 0.3), (-0.002, 0.3), (0.0, 0.3)])
def test_believed_pose_off_within_bounds_is_levelled(scene, dz, tilt):
    frame, T = scene
    Tb = _believed(T, dz, tilt)
    Ht, _ = rasterize(BOXES, GRID)
    inner = _inner(Ht)
    table = inner & (Ht == 0)
    raw = project_rgbd(frame, Tb, GRID, SPEC, level_table=False)
    lev = project_rgbd(frame, Tb, GRID, SPEC)
    assert lev.level is not None and lev.level.applied
    # the error is there without levelling: the table off its level by a millimetre or more somewhere
    assert raw.H[table].max() > 0.001 or (raw.H[table] == 0).mean() > 0.2
    # levelled: the table within half a millimetre, the boxes' tops within a millimetre
    assert np.abs(lev.H[table]).max() < 0.0006
    tops = inner & (Ht > 0)
    assert np.abs(lev.H[tops] - Ht[tops]).max() < 0.0012
    # the offset it found is the one put in (at the table centre, sign: the table seen high)
    assert lev.level.c == pytest.approx(dz, abs=0.0004)


def test_table_seen_high_blocks_no_finger_after_levelling(scene):
    frame, T = scene
    Tb = _believed(T, 0.0025)
    obs = observe_rgbd(frame, Tb, GRID, SPEC, walls=False)
    table = GRID.table_mask()
    Ht, _ = rasterize(BOXES, GRID)
    far = table & (Ht == 0)
    assert obs.finger_blocked[far].mean() < 0.15  # only around the boxes
    assert obs.table_level is not None and obs.table_level.applied
    raw = project_rgbd(frame, Tb, GRID, SPEC, level_table=False)
    assert (raw.H[far] > SPEC.obstacle_min_height).mean() > 0.5  # what the finger map would have seen


def test_plane_far_off_or_few_cells_is_not_applied():
    H = np.full(GRID.shape, -np.inf, np.float32)
    assert fit_table_plane(H, GRID) is None  # nothing measured
    H = np.zeros(GRID.shape, np.float32) + 0.0055  # within the band, but no calibration error is this big
    X, Y = GRID.cell_centres()
    H += (0.004 * X).astype(np.float32)
    lvl = fit_table_plane(H, GRID)
    assert lvl is not None and not lvl.applied and lvl.max_offset > 0.006
    H = (0.001 + 0.0 * X).astype(np.float32)
    lvl = fit_table_plane(H, GRID)
    assert lvl.applied and lvl.c == pytest.approx(0.001, abs=1e-6) and abs(lvl.a) < 1e-6


def test_depth_noise_on_the_table_is_measured_and_named():
    """The fit reports the table's noise (robust sigma) and the share of table cells that the
    noise lifts above the obstacle level; past SPECK_WARN the person is told, in one line."""
    from policies.table_level import SPECK_WARN

    rng = np.random.default_rng(7)
    quiet = fit_table_plane(np.zeros(GRID.shape, np.float32), GRID)
    assert quiet.noise_m == 0.0 and quiet.speck_fraction == 0.0 and quiet.noise_problem() == ""
    for sigma in (0.0005, 0.001, 0.0015):
        H = rng.normal(0.0, sigma, GRID.shape).astype(np.float32)
        lvl = fit_table_plane(H, GRID, speck_height=0.002)
        assert lvl.noise_m == pytest.approx(sigma, rel=0.1)
        share = float((H.reshape(-1)[np.abs(H.reshape(-1)) <= 0.006] > 0.002).mean())  # all cells, about the sample's
        assert lvl.speck_fraction == pytest.approx(share, abs=0.01)
    # 0.5 mm of noise: 0.0 % above 2 mm, nothing said; 1.5 mm: about 9 %, said, naming the level
    low = fit_table_plane(rng.normal(0.0, 0.0005, GRID.shape).astype(np.float32), GRID)
    assert low.speck_fraction < SPECK_WARN and low.noise_problem() == ""
    high = fit_table_plane(rng.normal(0.0, 0.0015, GRID.shape).astype(np.float32), GRID)
    msg = high.noise_problem()
    assert high.speck_fraction > SPECK_WARN and "too noisy" in msg and "obstacle_min_height = 2 mm" in msg
    assert "\n" not in msg and high.to_dict()["speck_fraction"] == high.speck_fraction
    # objects on the table are no specks: only cells within the band near the table are counted
    H = np.zeros(GRID.shape, np.float32)
    H[: GRID.rows // 3] = 0.03
    assert fit_table_plane(H, GRID).speck_fraction == 0.0
