"""Features: heightmap from RGB-D, target mask, visual states V (paper Section III-A3)."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from policies.features import FeatureSpec, Observation, TargetNotVisible, observe, observe_rgbd
from policies.grid import TableGrid
from policies.heightmap import heightmap_from_rgbd, project_rgbd
from policies.visual_state import crop_centered, push_target_state
from tests.synthetic import Box, CameraSpec, default_spec, obstacle, rasterize, render_rgbd

SPEC = default_spec()
GRID = SPEC.grid()
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def render():
    """render_rgbd, after one small render: a renderer that fails here fails the tests that
    use it (the README's set-up gives every machine an offscreen backend: EGL, Mesa's software
    renderer without a GPU)."""
    frame, _ = render_rgbd([Box((0, 0), (0.01, 0.01, 0.01))], CameraSpec(width=64, height=48))
    assert frame.depth.shape == (48, 64) and np.isfinite(frame.depth).any()
    return render_rgbd


def pooled_index(obs: Observation, offset_xy) -> tuple[int, int]:
    """Pooled V pixel holding the table point target + offset_xy (m)."""
    k = SPEC.crop_px // SPEC.pooled_px
    rc_t = obs.grid.xy_to_rc(obs.target_xy)
    rc_p = obs.grid.xy_to_rc(obs.target_xy + np.asarray(offset_xy))
    r, c = rc_p - rc_t + SPEC.crop_px // 2
    return int(r) // k, int(c) // k


# -- grid -------------------------------------------------------------------------------------
def test_grid_convention_and_round_trip():
    g = TableGrid(0.0012, 0.5, 0.5, 0.02)
    assert g.shape == (450, 450)
    assert g.table_mask().sum() == pytest.approx(0.25 / 0.0012**2, rel=0.02)
    xy = np.array([[0.1, 0.2], [-0.2, -0.05]])
    rc = g.xy_to_rc(xy)
    assert np.all(np.abs(g.rc_to_xy(rc) - xy) <= 0.0006 + 1e-12)
    # +y is image up (smaller row), +x is image right (larger column)
    assert g.xy_to_rc([0, 0.1])[0] < g.xy_to_rc([0, 0])[0]
    assert g.xy_to_rc([0.1, 0])[1] > g.xy_to_rc([0, 0])[1]


# -- spec ---------------------------------------------------------------------------------------
def test_spec_from_config_sections():
    cfg = tomllib.loads((ROOT / "config.toml").read_text())
    spec = FeatureSpec.from_mapping(cfg)
    assert spec == SPEC
    assert spec.target_hsv_low2 == (170, 120, 70) and spec.push_target_distance == (0.02, 0.10)
    assert "walls" not in spec.to_dict()  # walls are cell geometry, not a feature setting
    flat = SPEC.to_dict() | {"pixel_size": 0.002, "crop_px": 128, "pooled_px": 64}
    assert FeatureSpec.from_mapping(flat).pixel_size == 0.002
    with pytest.raises(ValueError, match="unknown"):
        FeatureSpec.from_mapping({"features": {"pixel_sise": 0.001}})
    with pytest.raises(ValueError, match="unknown"):
        FeatureSpec.from_mapping({"pixel_sise": 0.001})
    with pytest.raises(ValueError, match="missing"):  # no defaults of its own: the config has them
        FeatureSpec.from_mapping({"features": cfg["features"]})
    with pytest.raises(ValueError, match="multiple"):
        default_spec(crop_px=256, pooled_px=100)
    assert FeatureSpec.from_mapping(SPEC.to_dict()) == SPEC


# -- mask centroid from rendered frames ---------------------------------------------------------
CAMERAS = {
    "above_centre": CameraSpec(),
    "offset": CameraSpec(pos=(0.09, -0.07, 0.66)),
    "tilted": CameraSpec(pos=(0.16, 0.12, 0.62), lookat=(0.0, 0.0, 0.0)),
}
POSES = [((0.0, 0.0), 0.0), ((0.05, -0.03), 0.3), ((-0.12, 0.10), 1.1), ((0.15, 0.16), -0.7)]


@pytest.mark.parametrize("cam", list(CAMERAS))
@pytest.mark.parametrize("xy,yaw", POSES)
def test_lone_box_centroid_within_2mm(render, cam, xy, yaw):
    box = Box(xy, (0.02, 0.014, 0.012), yaw)
    frame, T = render([box], CAMERAS[cam])
    obs = observe_rgbd(frame, T, GRID, SPEC, walls=False)
    err = np.linalg.norm(obs.target_xy - np.asarray(xy))
    assert err < 0.002, f"centroid off by {1e3 * err:.2f} mm"
    assert abs(obs.target_height - box.height) < 0.002
    assert obs.target_half_size == pytest.approx(0.02, abs=0.003)
    hx = 0.25
    assert np.allclose(obs.edge_distances, [hx - obs.target_xy[0], obs.target_xy[0] + hx,
                                            hx - obs.target_xy[1], obs.target_xy[1] + hx])
    assert obs.wall_distances is None


def test_heightmap_heights_and_off_table(render):
    boxes = [Box((0.03, 0.02), (0.02, 0.02, 0.01)), obstacle((-0.1, -0.05), (0.025, 0.015, 0.02))]
    frame, T = render(boxes, CAMERAS["tilted"])
    H, C = heightmap_from_rgbd(frame, T, GRID, SPEC)
    assert H.dtype == np.float32 and H.shape == GRID.shape and C.shape == GRID.shape + (3,)
    Ht, _ = rasterize(boxes, GRID)
    table = GRID.table_mask()
    # away from object edges (a few cells), measured heights match the truth closely
    import cv2

    edges = cv2.dilate((cv2.Canny((Ht * 1000).astype(np.uint8), 1, 1) > 0).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    inner = table & ~edges
    assert np.abs(H[inner] - Ht[inner]).max() < 0.001
    assert np.all(H[~table] == 0) and np.all(C[~table] == 0)
    assert H.min() >= 0


# -- V values -----------------------------------------------------------------------------------
def test_visual_state_values_at_known_pixels(render):
    t = (0.02, 0.01)
    boxes = [
        Box(t, (0.018, 0.015, 0.01), 0.2),
        obstacle((t[0] + 0.065, t[1]), (0.015, 0.015, 0.02), 0.0, 0),  # tall, in the push disc
        obstacle((t[0], t[1] - 0.07), (0.02, 0.012, 0.006), 0.5, 1),  # short
        obstacle((t[0] - 0.13, t[1] + 0.04), (0.015, 0.015, 0.025), 0.0, 2),  # tall, outside disc
    ]
    frame, T = render(boxes, CAMERAS["offset"])
    obs = observe_rgbd(frame, T, GRID, SPEC, walls=False)
    V, Vo = obs.V_push_target, obs.V_push_obstacle
    assert V.shape == Vo.shape == (128, 128) and V.dtype == Vo.dtype == np.float32

    def patch(img, off):
        r, c = pooled_index(obs, off)
        return img[r - 1 : r + 2, c - 1 : c + 2]

    assert np.all(patch(V, (0, 0)) == 0.5)
    assert np.all(patch(Vo, (0, 0)) == 0.5)
    for off in [(0.065, 0.0), (0.0, -0.07), (-0.13, 0.04)]:
        assert np.all(patch(V, off) == 1.0), off
    assert np.all(patch(V, (-0.05, -0.06)) == 0.0)  # bare table
    assert np.all(patch(Vo, (0.065, 0.0)) == 1.0)  # taller and inside the disc
    assert np.all(patch(Vo, (0.0, -0.07)) == 0.0)  # shorter than the target
    assert np.all(patch(Vo, (-0.13, 0.04)) == 0.0)  # outside the disc
    assert set(np.unique(V)) <= {0.0, 0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875, 1.0}


def test_visual_state_from_raster_and_rotation():
    t = (-0.05, 0.04)
    boxes = [Box(t, (0.015, 0.015, 0.01)), obstacle((t[0] + 0.06, t[1]), (0.012, 0.012, 0.02))]
    H, M = rasterize(boxes, GRID)
    obs = observe(H, M, GRID, SPEC, walls=False)
    assert np.linalg.norm(obs.target_xy - t) < 0.001
    r, c = pooled_index(obs, (0.06, 0.0))
    assert obs.V_push_target[r, c] == 1.0
    # rotate the scene 90 deg counter-clockwise: the obstacle at +x appears at +y
    V90 = push_target_state(obs.H, obs.M, obs.target_rc, SPEC, rotation=math.pi / 2)
    r2, c2 = pooled_index(obs, (0.0, 0.06))
    assert V90[r2, c2] == 1.0 and V90[r, c] == 0.0
    assert V90[64, 64] == 0.5
    assert np.array_equal(push_target_state(obs.H, obs.M, obs.target_rc, SPEC, rotation=2 * math.pi), obs.V_push_target)


def test_crop_pads_outside_grid_with_zeros():
    img = np.ones((10, 10), np.float32)
    out = crop_centered(img, (0, 9), 8)
    assert out[4, 4] == 1.0 and out[3, 4] == 0.0 and out[4, 5] == 0.0 and out[7, 0] == 1.0
    assert out.sum() == 4 * 5  # rows 0..3, cols 5..9 of img


# -- missing depth ------------------------------------------------------------------------------
def test_random_depth_holes_change_little(render):
    boxes = [Box((0.0, 0.0), (0.02, 0.015, 0.01), 0.4), obstacle((0.06, 0.02), (0.02, 0.02, 0.02), 0.1),
             obstacle((-0.05, -0.06), (0.03, 0.01, 0.007), -0.3, 1)]
    frame, T = render(boxes, CAMERAS["above_centre"])
    H0 = project_rgbd(frame, T, GRID, SPEC).H
    depth = frame.depth.copy()
    depth[np.random.default_rng(0).random(depth.shape) < 0.3] = 0.0
    holey = type(frame)(color=frame.color, depth=depth, intrinsics=frame.intrinsics, timestamp=0.0)
    r1 = project_rgbd(holey, T, GRID, SPEC)
    H1 = r1.H
    assert r1.hole_fraction > 0.1  # the holes were really there
    table = GRID.table_mask()
    bad = (np.abs(H1 - H0) > 0.002) & table
    assert bad.mean() < 0.005
    import cv2

    near_edge = cv2.dilate(cv2.Canny((H0 * 1000).astype(np.uint8), 1, 1), np.ones((5, 5), np.uint8)) > 0
    assert not np.any(bad & ~near_edge), "holes changed heights away from object edges"
    o0, o1 = observe_rgbd(frame, T, GRID, SPEC, walls=False), observe_rgbd(holey, T, GRID, SPEC, walls=False)
    assert np.linalg.norm(o0.target_xy - o1.target_xy) < 0.001
    assert np.mean(np.abs(o0.V_push_target - o1.V_push_target)) < 0.005


def test_large_depth_holes_make_no_fake_table_or_obstacle(render):
    big = obstacle((0.06, 0.0), (0.045, 0.045, 0.015))
    boxes = [Box((-0.08, 0.05), (0.02, 0.02, 0.01)), big]
    cam = CAMERAS["above_centre"]
    frame, T = render(boxes, cam)
    K = cam.intrinsics()
    Tc = np.linalg.inv(T)

    def pixel(x, y, z):
        p = Tc @ np.array([x, y, z, 1.0])
        return int(round(K.fx * p[0] / p[2] + K.cx)), int(round(K.fy * p[1] / p[2] + K.cy))

    depth = frame.depth.copy()
    u, v = pixel(0.06, 0.0, 0.03)  # middle of the big box top
    depth[v - 20 : v + 20, u - 20 : u + 20] = 0.0
    u, v = pixel(-0.05, -0.12, 0.0)  # bare table
    depth[v - 25 : v + 25, u - 25 : u + 25] = 0.0
    holey = type(frame)(color=frame.color, depth=depth, intrinsics=frame.intrinsics, timestamp=0.0)
    H = heightmap_from_rgbd(holey, T, GRID, SPEC)[0]
    r, c = GRID.xy_to_rc([0.06, 0.0])
    assert np.all(np.abs(H[r - 15 : r + 15, c - 15 : c + 15] - 0.03) < 0.001)
    r, c = GRID.xy_to_rc([-0.05, -0.12])
    assert np.all(H[r - 20 : r + 20, c - 20 : c + 20] < SPEC.obstacle_min_height)


def test_nan_and_inf_depth_count_as_missing(render):
    frame, T = render([Box((0.0, 0.0), (0.02, 0.02, 0.01))], CAMERAS["above_centre"])
    depth = frame.depth.copy()
    depth[::7, ::5] = np.nan
    depth[3::11, ::3] = np.inf
    H = heightmap_from_rgbd(type(frame)(frame.color, depth, frame.intrinsics, 0.0), T, GRID, SPEC)[0]
    H0 = heightmap_from_rgbd(frame, T, GRID, SPEC)[0]
    assert np.isfinite(H).all() and np.mean(np.abs(H - H0) > 0.002) < 0.005


# -- target not visible -------------------------------------------------------------------------
def test_target_not_visible(render):
    frame, T = render([obstacle((0.0, 0.0), (0.02, 0.02, 0.01))], CAMERAS["above_centre"])
    with pytest.raises(TargetNotVisible):
        observe_rgbd(frame, T, GRID, SPEC, walls=False)
    H, M = rasterize([Box((0.0, 0.0), (0.005, 0.005, 0.01))], GRID)  # ~70 pixels
    with pytest.raises(TargetNotVisible, match="min_target_pixels"):
        observe(H, M, GRID, SPEC, walls=False)
    assert issubclass(TargetNotVisible, ValueError)


def test_visibility_counts_the_target_with_its_depth_holes_filled():
    """Depth holes take the colour out of the cells they hit, so a target seen through a noisy
    camera shows as a component with holes. It counts as visible by the mask the features use
    (filled to its convex hull), not by its raw pixels; a target that small without holes is
    still not visible."""
    from policies.mask import detect_target_mask

    color = np.zeros((60, 60, 3), np.uint8)
    color[20:36, 20:36] = (230, 30, 30)  # 256 pixels of the target's red
    color[24:32, 24:32] = 0  # an 8 x 8 hole: 192 pixels left, below min_target_pixels = 200
    assert SPEC.min_target_pixels == 200
    M = detect_target_mask(color, SPEC)
    assert np.count_nonzero(M) == 256 and M[28, 28]
    from policies.mask import target_geometry

    raw = np.zeros(GRID.shape, bool)  # a raw mask (observe's input) is held to the same count
    raw[100:116, 100:116] = True
    raw[104:112, 104:112] = False
    assert target_geometry(raw, None, GRID, SPEC).pixels == 256
    color[20:36, 20:36] = 0
    color[20:33, 20:35] = (230, 30, 30)  # 195 pixels, solid
    with pytest.raises(TargetNotVisible, match="195 pixels"):
        detect_target_mask(color, SPEC)


def test_walls_give_wall_distances():
    H, M = rasterize([Box((0.2, 0.0), (0.02, 0.02, 0.01))], GRID)
    obs = observe(H, M, GRID, SPEC, walls=True)
    assert obs.walls and np.allclose(obs.wall_distances, obs.edge_distances)
    assert obs.edge_gaps[0] == pytest.approx(0.03, abs=0.0015)


def test_observe_takes_raw_masks_and_checks_the_grid():
    box = Box((0.04, -0.06), (0.02, 0.015, 0.01), 0.5)
    H, M = rasterize([box], GRID)
    holey = M & (np.random.default_rng(1).random(M.shape) > 0.3)  # e.g. a sparse ray cast
    holey[GRID.xy_to_rc([-0.1, 0.1])[0], GRID.xy_to_rc([-0.1, 0.1])[1]] = True  # a stray pixel
    obs = observe(H, holey, GRID, SPEC, walls=False)
    assert np.linalg.norm(obs.target_xy - np.asarray(box.xy)) < 0.001
    assert obs.M.sum() >= 0.97 * M.sum() and not obs.M[GRID.xy_to_rc([-0.1, 0.1])[0], GRID.xy_to_rc([-0.1, 0.1])[1]]
    assert abs(obs.target_height - box.height) < 1e-6
    with pytest.raises(ValueError, match="pixel_size"):
        observe(H, M, GRID, default_spec(pixel_size=0.0012 * 1.0001), walls=False)



# -- the compiled per-pixel pass against OpenCV -----------------------------------------------------
def _reference_splat(depth, K, T, grid, z_max):
    """The heightmap's per-pixel pass the plain way: cv2.transform of the float32 points,
    the keep test, np.maximum.at; the top pixel of each cell the last of its highest."""
    h, w = depth.shape
    u = (np.arange(w, dtype=np.float32) - np.float32(K.cx)) / np.float32(K.fx)
    v = (np.arange(h, dtype=np.float32) - np.float32(K.cy)) / np.float32(K.fy)
    d = depth.astype(np.float32)
    P = np.stack([(u[None, :] * d).ravel(), (v[:, None] * d).ravel(), d.ravel()], axis=1)
    ps, R, t = grid.pixel_size, T[:3, :3], T[:3, 3]
    A = np.empty((3, 4))
    A[0, :3], A[0, 3] = R[0] / ps, (t[0] - grid.x_min) / ps
    A[1, :3], A[1, 3] = -R[1] / ps, (grid.y_max - t[1]) / ps
    A[2, :3], A[2, 3] = R[2], t[2]
    import cv2

    # one row per call: cv2.transform computes a call's last few items on its scalar path
    Q = np.concatenate([cv2.transform(P[r * w:(r + 1) * w + 8].reshape(-1, 1, 3), A).reshape(-1, 3)[:w]
                        for r in range(h)])
    with np.errstate(invalid="ignore"):
        keep = ((d.ravel() > 0) & (d.ravel() < np.inf) & (Q[:, 0] >= 0) & (Q[:, 0] < grid.cols)
                & (Q[:, 1] >= 0) & (Q[:, 1] < grid.rows) & (Q[:, 2] <= np.float32(z_max)))
    src = np.flatnonzero(keep)
    lin = Q[src, 1].astype(np.int64) * grid.cols + Q[src, 0].astype(np.int64)
    hmax = np.full(grid.rows * grid.cols, -np.inf, np.float32)
    np.maximum.at(hmax, lin, Q[src, 2])
    top = np.full(hmax.size, -1, np.int64)
    is_top = Q[src, 2] >= hmax[lin]
    top[lin[is_top]] = src[is_top]  # in pixel order: the last of equal ones stays
    return hmax, top, int(src.size), A


@pytest.mark.parametrize("cam", list(CAMERAS))
def test_the_compiled_pixel_pass_gives_the_numbers_of_opencv(render, cam):
    import policies.heightmap as hm

    boxes = [Box((0.0, 0.0), (0.02, 0.015, 0.01), 0.4), obstacle((0.06, 0.02), (0.02, 0.02, 0.02), 0.1),
             obstacle((-0.2, -0.21), (0.03, 0.01, 0.007), -0.3, 1)]
    frame, T = render(boxes, CAMERAS[cam])
    depth = frame.depth.astype(np.float32)
    rng = np.random.default_rng(1)
    depth[rng.random(depth.shape) < 0.05] = 0.0
    depth[rng.random(depth.shape) < 0.01] = np.nan
    depth[rng.random(depth.shape) < 0.01] = np.inf
    depth[rng.random(depth.shape) < 0.01] = -0.5
    want_h, want_top, want_n, A = _reference_splat(depth, frame.intrinsics, T, GRID, SPEC.max_point_height)
    hmax, top, n = hm._splat(depth, frame.intrinsics, A, GRID, SPEC.max_point_height)
    assert n == want_n and n > 1000
    np.testing.assert_array_equal(hmax, want_h)
    np.testing.assert_array_equal(top, want_top)
