"""The MuJoCo twin: scene generation, ground truth, ray casting, camera and fingertip physics."""

import numpy as np
import pytest

from hardware.sim.cell import CellSpec
from hardware.sim.twin import Twin, TwinSettings
from hardware.sim.camera import TwinCamera
from hardware.sim.fingertip import FingertipPusher
from hardware.sim.ground_truth import footprint, polygon_distance
from hardware.sim.raycast import RayGrid, raycast_heightmap
from hardware.sim.scene import ObjectSpec, SceneSpec, yaw_quat
from hardware.sim.scenes import generate_scene


def _cell(walls=False):
    T = np.eye(4)
    T[:3, 3] = (0.4, 0.0, 0.0)
    return CellSpec(T_base_table=T, size_x=0.5, size_y=0.5, walls=walls)


def _twin(mode="fingertip", walls=False):
    return Twin(TwinSettings(_cell(walls), mode=mode))


def _lone_box_scene(xy=(0.0, 0.0), yaw=0.3, half=(0.02, 0.015, 0.01), obstacles=()):
    objs = [ObjectSpec("target", half, (*xy, half[2]), yaw_quat(yaw), True, (0.9, 0.1, 0.1, 1))]
    for i, (oxy, ohalf) in enumerate(obstacles):
        objs.append(ObjectSpec(f"obstacle_{i}", ohalf, (*oxy, ohalf[2]), yaw_quat(0.0)))
    return SceneSpec("custom", 0, objs)


def test_walled_scenes_need_a_walled_cell():
    with pytest.raises(ValueError, match="need a cell with walls"):
        generate_scene("env3", 0, _cell(walls=False))
    # The walls are the cell's: a walled twin builds them around any scene.
    tw = _twin(walls=True)
    tw.load(_lone_box_scene())
    assert len(tw.world.wall_geoms) == 4 and len(_twin().load(_lone_box_scene()).wall_geoms) == 0


@pytest.mark.parametrize("env", ["env1", "env2", "env3"])
def test_same_seed_gives_same_scene(env):
    walls = env == "env3"
    a = generate_scene(env, 7, _cell(walls))
    b = generate_scene(env, 7, _cell(walls))
    assert a.to_json() == b.to_json()
    c = generate_scene(env, 8, _cell(walls))
    assert c.to_json() != a.to_json()


def test_env_object_counts_and_sizes():
    for seed in range(6):
        s1 = generate_scene("env1", seed, _cell())
        # 8-13 obstacles are drawn; a few may be removed (fell, resting on the target).
        assert 1 + 5 <= len(s1.objects) <= 14
        t = s1.target.half_size
        assert 0.005 <= t[2] <= 0.02 and t[0] <= 0.03 and t[1] <= t[0] + 1e-12
        s2 = generate_scene("env2", seed, _cell())
        assert len(s2.objects) <= 7
        assert all(o.half_size[:2] == (0.03, 0.02) for o in s2.obstacles)
        assert len(generate_scene("env3", seed, _cell(walls=True)).objects) >= 6


def test_generated_scene_target_visible_upright_and_on_table():
    for seed in range(5):
        tw = _twin()
        scene = tw.new_scene("env1", seed)
        gt = tw.ground_truth(0.03)
        assert not gt.target_fell and not gt.target_flipped
        assert scene.info["target_pixels"] >= 200


def test_polygon_distance_of_boxes():
    T1, T2 = np.eye(4), np.eye(4)
    T2[0, 3] = 0.1
    a = footprint(T1, (0.02, 0.01, 0.01))
    b = footprint(T2, (0.03, 0.01, 0.01))
    assert polygon_distance(a, b) == pytest.approx(0.05, abs=1e-9)
    T2[0, 3] = 0.04
    assert polygon_distance(a, footprint(T2, (0.03, 0.01, 0.01))) == 0.0


def test_singulated_ground_truth_follows_distance():
    tw = _twin()
    tw.load(_lone_box_scene(yaw=0.0, obstacles=[((0.02 + 0.05 + 0.01, 0.0), (0.01, 0.01, 0.01))]))
    gt = tw.ground_truth(0.03)
    assert gt.nearest_obstacle_distance == pytest.approx(0.05, abs=1e-3)
    assert gt.singulated
    tw.load(_lone_box_scene(yaw=0.0, obstacles=[((0.02 + 0.02 + 0.01, 0.0), (0.01, 0.01, 0.01))]))
    assert not tw.ground_truth(0.03).singulated


def test_raycast_heightmap_sees_box_height_and_target():
    tw = _twin()
    tw.load(_lone_box_scene(xy=(0.05, -0.03), yaw=0.0, half=(0.02, 0.015, 0.01)))
    grid = RayGrid.square((0.0, 0.0), 0.1, 0.002)
    H, gid = raycast_heightmap(tw.world, grid)
    X, Y = grid.xy()
    on = (np.abs(X - 0.05) < 0.018) & (np.abs(Y + 0.03) < 0.013)
    assert np.allclose(H[on], 0.02, atol=5e-4)
    assert np.all(gid[on] == tw.world.target_geom)
    off = (np.abs(X - 0.05) > 0.03) | (np.abs(Y + 0.03) > 0.03)
    assert np.allclose(H[off], 0.0, atol=1e-6)


def _camera_settings(camera: str, width: int, height: int):
    from hardware.sim.camera import TwinCameraSettings

    return TwinCameraSettings(camera=camera, width=width, height=height, depth_min=0.2, depth_max=1.5, depth_noise=0.0)


def test_twin_camera_depth_and_projection_match_geometry():
    tw = _twin()
    tw.load(_lone_box_scene(xy=(0.05, 0.04), yaw=0.0, half=(0.02, 0.02, 0.01)))
    cam = TwinCamera(tw, _camera_settings("overhead", 640, 480))
    f = cam.capture()
    assert f.color.shape == (480, 640, 3) and f.depth.dtype == np.float32
    K = f.intrinsics.matrix()
    T_cam_base = np.linalg.inv(f.T_base_camera)
    # The top centre of the box projects to a red pixel whose depth is camera height - 0.02.
    p_base = tw.world.T_base_table @ np.array([0.05, 0.04, 0.02, 1.0])
    pc = T_cam_base @ p_base
    u, v, _ = K @ (pc[:3] / pc[2])
    px = f.color[int(round(v)), int(round(u))]
    assert px[0] > 150 and px[1] < 80 and px[2] < 80
    assert f.depth[int(round(v)), int(round(u))] == pytest.approx(0.75 - 0.02, abs=1e-3)
    # A bare table point: depth 0.75.
    q = T_cam_base @ (tw.world.T_base_table @ np.array([-0.15, -0.15, 0.0, 1.0]))
    u, v, _ = K @ (q[:3] / q[2])
    assert f.depth[int(round(v)), int(round(u))] == pytest.approx(0.75, abs=1e-3)
    cam.stop()


def test_camera_fault_injection():
    from hardware.errors import CameraTimeout

    tw = _twin()
    tw.load(_lone_box_scene())
    cam = TwinCamera(tw, _camera_settings("overhead", 320, 240), faults={"timeout_after": 1, "hole_fraction": 0.5})
    f = cam.capture()
    assert 0.4 < float((f.depth == 0).mean()) < 0.6
    with pytest.raises(CameraTimeout):
        cam.capture()
    cam.stop()


def test_fingertip_push_moves_the_object_along_the_push():
    tw = _twin()
    tw.load(_lone_box_scene(xy=(0.0, 0.0), yaw=0.0, half=(0.015, 0.015, 0.01)))
    p0 = tw.world.object_pose("target")[:3, 3].copy()
    seg = np.array([[-0.04, 0.0, 0.01], [0.06, 0.0, 0.01]])
    res = FingertipPusher(tw).execute([seg])
    p1 = tw.world.object_pose("target")[:3, 3]
    assert not res.start_collision
    # The finger ends 0.06 past the centre; the box's near face was at -0.015.
    assert 0.06 < p1[0] - p0[0] < 0.085
    assert abs(p1[1] - p0[1]) < 0.01
    tracked = np.array(res.tracked)
    assert np.abs(tracked[:, 1]).max() < 0.001 and np.abs(tracked[:, 2] - 0.01).max() < 0.001


def test_fingertip_start_on_an_object_is_a_collision():
    tw = _twin()
    tw.load(_lone_box_scene(xy=(0.0, 0.0), half=(0.02, 0.02, 0.01)))
    res = FingertipPusher(tw).execute([np.array([[0.0, 0.0, 0.01], [0.05, 0.0, 0.01]])])
    assert res.start_collision


def test_fingertip_push_into_a_wall_stops_on_force():
    tw = _twin(walls=True)  # walls are the cell's
    tw.load(_lone_box_scene(xy=(0.20, 0.0), yaw=0.0, half=(0.015, 0.015, 0.01)))
    res = FingertipPusher(tw, force_limit=12.0).execute([np.array([[0.16, 0.0, 0.01], [0.30, 0.0, 0.01]])])
    assert res.stopped_by_force and res.max_force > 12.0


def test_box_heightmap_agrees_with_ray_casting():
    from hardware.sim.box_heightmap import world_box_heightmap

    tw = _twin()
    for seed in (0, 3):
        tw.new_scene("env1", seed)
        t = tw.world.object_pose("target")[:2, 3]
        grid = RayGrid.square(tuple(t), 0.1, 0.0012)
        H_ray, g_ray = raycast_heightmap(tw.world, grid)
        H_box, g_box = world_box_heightmap(tw.world, grid)
        diff = np.abs(H_ray - H_box)
        # Equal but for cells along box edges: the rays come from 3 m up, not from infinity,
        # so a 4 cm tall box 10 cm off the rays' axis is seen ~1 px displaced.
        assert (diff > 0.001).mean() < 0.03
        assert np.median(diff[H_box > 0]) < 1e-4
        tgt = tw.world.target_geom
        assert ((g_ray == tgt) == (g_box == tgt)).mean() > 0.998
        assert (g_box == tgt).sum() > 150


def test_generated_scenes_are_never_already_singulated():
    tw = _twin()
    for seed in range(12):
        tw.new_scene("env1", seed)
        assert not tw.ground_truth(0.03).singulated


def test_top_view_covers_the_whole_table_and_matches_the_true_poses():
    from policies.twin_sensing import TwinTopViewSensor
    from tests.synthetic import default_spec

    tw = _twin()
    tw.load(_lone_box_scene(xy=(0.2, 0.2), yaw=0.0, obstacles=[((-0.2, -0.2), (0.01, 0.01, 0.015))]))
    spec = default_spec()
    H, M = TwinTopViewSensor(tw, spec, method="boxes").images()
    g = spec.grid()
    # Both boxes, at opposite corners of the table, are in the one heightmap.
    assert H[tuple(g.xy_to_rc(np.array([0.2, 0.2])))] == pytest.approx(0.02, abs=1e-4)
    assert H[tuple(g.xy_to_rc(np.array([-0.2, -0.2])))] == pytest.approx(0.03, abs=1e-4)
    assert M[tuple(g.xy_to_rc(np.array([0.2, 0.2])))] and not M[tuple(g.xy_to_rc(np.array([-0.2, -0.2])))]
    obs = TwinTopViewSensor(tw, spec).observe()
    assert np.linalg.norm(obs.target_xy - [0.2, 0.2]) < 0.0015
