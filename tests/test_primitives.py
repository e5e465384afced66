"""Primitives (push-target, push-obstacle, slide) and the visual singulation check."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from policies.features import FeatureSpec, observe, observe_rgbd
from policies.primitives import (
    action_spaces,
    push_obstacle,
    push_obstacle_valid,
    push_target,
    slide,
    slide_valid,
)
from policies.push import Invalid, Push
from policies.singulation import visual_singulated
from tests.synthetic import Box, CameraSpec, default_spec, obstacle, random_scene, rasterize, render_rgbd

SPEC = default_spec()
GRID = SPEC.grid()
THETAS = np.linspace(-math.pi, math.pi, 36, endpoint=False)
# At seed 11 every direction gives a valid push-target in both rendered scenes (36 of 36);
# the test asks for 90 %, as of the rasterised scenes, to leave room for another renderer.
VALID_RENDERED = math.ceil(0.9 * len(THETAS))


def obs_of(boxes, spec=SPEC, walls=False):
    H, M = rasterize(boxes, GRID)
    return observe(H, M, GRID, spec, walls=walls)


def patch_is_table(H, M, xy, half: float) -> bool:
    """Every cell whose centre lies in the square of half-side ``half`` around xy is table."""
    X, Y = GRID.cell_centres()
    sq = (np.abs(X - xy[0]) <= half) & (np.abs(Y - xy[1]) <= half)
    return not np.any(sq & ((H > SPEC.obstacle_min_height) | M))


def check_push_target(obs, H_true, M_true, theta, d):
    p = push_target(obs, theta, d, SPEC)
    if isinstance(p, Invalid):
        assert "off the table" in p.reason or "no free start" in p.reason, p.reason
        return False
    half = SPEC.fingertip_radius + SPEC.finger_clearance
    assert patch_is_table(H_true, M_true, p.p1, half), f"finger patch at p1 {p.p1} touches an object (theta={theta:.2f})"
    u = np.array([math.cos(theta), math.sin(theta)])
    rel = p.p1 - obs.target_xy
    assert rel @ u < 0, "p1 must lie behind the target"
    assert abs(rel[0] * u[1] - rel[1] * u[0]) < 1e-9, "p1 must lie on the push line"
    assert np.allclose(p.p2, obs.target_xy + d * u)
    assert p.height == pytest.approx(max(obs.target_height / 2, SPEC.fingertip_radius))
    assert p.primitive == "push_target" and p.action == (theta, d) and len(p.segments) == 1
    return True


# -- push-target --------------------------------------------------------------------------------
def test_push_target_start_never_on_an_obstacle_random_scenes():
    rng = np.random.default_rng(7)
    n_valid = n_total = 0
    for k in range(25):
        boxes = random_scene(rng, n_obstacles=int(rng.integers(8, 14)), gap=0.001, same_height=k % 5 == 0)
        H, M = rasterize(boxes, GRID)
        obs = observe(H, M, GRID, SPEC, walls=False)
        for theta in THETAS + rng.uniform(0, 0.17):
            n_total += 1
            n_valid += check_push_target(obs, H, M, float(theta), float(rng.uniform(0.02, 0.10)))
    assert n_valid > 0.9 * n_total


def test_push_target_start_rendered_scenes():
    """Seen through a rendered camera, every valid push-target starts on free table (the
    checks of check_push_target against the exact scene), and most directions give one."""
    rng = np.random.default_rng(11)
    cams = [CameraSpec(), CameraSpec(pos=(0.12, -0.1, 0.62), lookat=(0.0, 0.0, 0.0))]
    for cam in cams:
        boxes = random_scene(rng, n_obstacles=10, gap=0.003)
        frame, T = render_rgbd(boxes, cam)
        obs = observe_rgbd(frame, T, GRID, SPEC, walls=False)
        H, M = rasterize(boxes, GRID)
        n_valid = sum(check_push_target(obs, H, M, float(theta), 0.05) for theta in THETAS)
        assert n_valid >= VALID_RENDERED, (cam, n_valid)


def test_push_target_first_free_point_and_beside_a_lone_target():
    obs = obs_of([Box((0.0, 0.0), (0.02, 0.01, 0.01))])
    # push along +x: the finger starts on -x, just clear of the target's -x face
    p = push_target(obs, 0.0, 0.05, SPEC)
    clear = SPEC.fingertip_radius + SPEC.finger_clearance
    assert -0.02 - clear - 0.003 < p.p1[0] < -0.02 - clear + 0.0006
    assert abs(p.p1[1]) < 1e-9


def test_push_target_off_table_and_edge_margin():
    near_edge = obs_of([Box((0.235, 0.0), (0.01, 0.01, 0.01))])
    p = push_target(near_edge, math.pi, 0.05, SPEC)  # finger would start beyond x = 0.25
    assert isinstance(p, Invalid) and "off the table" in p.reason
    assert isinstance(push_target(near_edge, 0.0, 0.05, SPEC), Push)  # may push it off: allowed
    o = obs_of([Box((0.21, 0.0), (0.01, 0.01, 0.01))])  # p1 near x = 0.228, 0.022 from the edge
    assert isinstance(push_target(o, math.pi, 0.05, SPEC), Push)
    strict = replace(SPEC, p1_edge_margin=0.03)
    p = push_target(o, math.pi, 0.05, strict)
    assert isinstance(p, Invalid) and "within 0.03 m" in p.reason


def test_push_target_start_keeps_the_finger_out_of_the_walls():
    # Env-3's walls stand on the table edges and the heightmap does not show them: a finger put
    # down closer to an edge than its radius plus clearance would stand in a wall (the twin's
    # "finger hit an object at the push start"). Without walls such a start is a plain Push.
    reach = SPEC.fingertip_radius + SPEC.finger_clearance
    box = [Box((-0.226, 0.0), (0.01, 0.01, 0.01))]  # -x face at -0.236: p1 would be ~0.006 from the edge
    free = push_target(obs_of(box), 0.0, 0.05, SPEC)
    assert isinstance(free, Push) and 0.25 + free.p1[0] < reach
    walled = push_target(obs_of(box, walls=True), 0.0, 0.05, SPEC)
    assert isinstance(walled, Invalid) and "no free start" in walled.reason
    # away from the walls the start is the same with and without them
    assert np.allclose(push_target(obs_of(box, walls=True), math.pi / 2, 0.05, SPEC).p1,
                       push_target(obs_of(box), math.pi / 2, 0.05, SPEC).p1)
    rng = np.random.default_rng(3)
    starts = 0
    for _ in range(10):
        obs = obs_of(random_scene(rng, n_obstacles=10, gap=0.002), walls=True)
        for theta in THETAS:
            p = push_target(obs, float(theta), 0.05, SPEC)
            if isinstance(p, Push):
                starts += 1
                assert 0.25 - np.abs(p.p1).max() >= reach - 1e-9, p.p1
    assert starts > 200


def test_pushes_stop_at_the_walls():
    # With walls a push ends where the finger would meet one (it cannot go into a wall, and an
    # end beyond it is outside the workspace); without walls the same push runs its full length.
    reach = SPEC.fingertip_radius + SPEC.finger_clearance
    box = [Box((0.18, 0.0), (0.01, 0.01, 0.01))]
    open_table = push_target(obs_of(box), 0.0, 0.1, SPEC)
    assert open_table.action == (0.0, 0.1) and open_table.p2[0] == pytest.approx(0.28, abs=1e-3)
    walled = push_target(obs_of(box, walls=True), 0.0, 0.1, SPEC)
    assert isinstance(walled, Push)
    assert walled.p2[0] == pytest.approx(0.25 - reach, abs=1e-3) and walled.action[1] == pytest.approx(walled.p2[0] - 0.18, abs=1e-3)
    diag = push_target(obs_of(box, walls=True), math.pi / 4, 0.1, SPEC)  # the +x wall cuts it first
    assert diag.p2[0] == pytest.approx(0.25 - reach, abs=1e-3) and diag.p2[1] > 0
    at_wall = [Box((0.232, 0.0), (0.01, 0.01, 0.01))]  # the wall leaves < 2 cm to push it toward +x
    p = push_target(obs_of(at_wall, walls=True), 0.0, 0.05, SPEC)
    assert isinstance(p, Invalid) and "a wall" in p.reason
    assert isinstance(push_target(obs_of(at_wall), 0.0, 0.05, SPEC), Push)
    # push-obstacle: from the target centre toward the wall
    scene = [Box((0.2, 0.0), (0.01, 0.01, 0.005)), obstacle((0.225, 0.0), (0.008, 0.008, 0.01), 0.0, 0)]
    full = push_obstacle(obs_of(scene), 0.0, SPEC)
    cut = push_obstacle(obs_of(scene, walls=True), 0.0, SPEC)
    assert isinstance(full, Push) and full.p2[0] > 0.25
    assert isinstance(cut, Push) and cut.p2[0] == pytest.approx(0.25 - reach, abs=1e-3)
    near = [Box((0.225, 0.0), (0.01, 0.01, 0.005)), obstacle((0.2, 0.025), (0.008, 0.008, 0.01), 0.0, 0)]
    p = push_obstacle(obs_of(near, walls=True), 0.0, SPEC)  # 1.7 cm of room: less than half the push
    assert isinstance(p, Invalid) and "a wall" in p.reason
    assert isinstance(push_obstacle(obs_of(near, walls=True), math.pi, SPEC), Push)


def test_push_target_height_and_action_checks():
    tall = obs_of([Box((0.0, 0.0), (0.02, 0.02, 0.015))])
    assert push_target(tall, 1.0, 0.05, SPEC).height == pytest.approx(0.015, abs=1e-6)
    flat = obs_of([Box((0.0, 0.0), (0.02, 0.02, 0.003))])
    assert push_target(flat, 1.0, 0.05, SPEC).height == SPEC.fingertip_radius
    with pytest.raises(ValueError):
        push_target(tall, 0.0, 0.2, SPEC)
    with pytest.raises(ValueError):
        push_target(tall, float("nan"), 0.05, SPEC)


# -- push-obstacle ------------------------------------------------------------------------------
def ring(t, h, r=0.05, n=6, half=(0.012, 0.012)):
    return [obstacle((t[0] + r * math.cos(a), t[1] + r * math.sin(a)), (*half, h / 2), a, i)
            for i, a in enumerate(np.linspace(0, 2 * math.pi, n, endpoint=False))]


def test_push_obstacle_invalid_with_only_shorter_neighbours():
    t = (0.0, 0.02)
    obs = obs_of([Box(t, (0.015, 0.015, 0.01))] + ring(t, 0.012))
    assert not push_obstacle_valid(obs, SPEC)
    p = push_obstacle(obs, 0.3, SPEC)
    assert isinstance(p, Invalid) and "no obstacle taller" in p.reason
    # only slightly taller than the target: the finger (top + finger_margin) passes over it
    obs = obs_of([Box(t, (0.015, 0.015, 0.01))] + ring(t, 0.023))
    assert not push_obstacle_valid(obs, SPEC)


def test_push_obstacle_valid_with_a_taller_neighbour():
    t = (0.03, -0.02)
    target = Box(t, (0.015, 0.015, 0.01))
    tall = obstacle((t[0] - 0.05, t[1] + 0.02), (0.015, 0.01, 0.02), 0.4)
    obs = obs_of([target, tall] + ring(t, 0.01, r=0.06, n=4))
    assert push_obstacle_valid(obs, SPEC)
    p = push_obstacle(obs, 2.7, SPEC)
    assert isinstance(p, Push) and p.primitive == "push_obstacle" and p.action == (2.7,)
    assert np.allclose(p.p1, obs.target_xy)
    assert p.height == pytest.approx(obs.target_height + SPEC.fingertip_radius + SPEC.finger_clearance)
    assert p.height - SPEC.fingertip_radius >= obs.target_height + SPEC.finger_clearance - 1e-12  # clears the top
    assert np.linalg.norm(p.p2 - p.p1) == pytest.approx(SPEC.push_obstacle_distance + obs.target_half_size)
    assert np.allclose(p.segments[0][:, 2], p.height)
    # the same tall obstacle far away is not accessible
    far = obstacle((t[0] - 0.15, t[1]), (0.015, 0.01, 0.02))
    assert not push_obstacle_valid(obs_of([target, far]), SPEC)


# -- slide --------------------------------------------------------------------------------------
def test_slide_only_near_a_wall():
    centre = [Box((0.0, 0.0), (0.015, 0.015, 0.01))]
    at_wall = [Box((0.22, 0.05), (0.015, 0.015, 0.01))]  # 0.015 m from the +x wall
    assert isinstance(slide(obs_of(at_wall), SPEC), Invalid)
    assert "walls" in slide(obs_of(at_wall), SPEC).reason
    p = slide(obs_of(centre, walls=True), SPEC)
    assert isinstance(p, Invalid) and "from the nearest wall" in p.reason
    ok, _ = slide_valid(obs_of(at_wall, walls=True), SPEC)
    assert ok
    assert isinstance(slide(obs_of(at_wall, walls=True), SPEC), Push)


def test_slide_geometry():
    obs = obs_of([Box((0.22, 0.05), (0.015, 0.015, 0.01))], walls=True)
    p = slide(obs, SPEC)
    assert isinstance(p, Push) and p.primitive == "slide" and p.action == () and len(p.segments) == 2
    c = obs.target_xy
    u = -c / np.linalg.norm(c)
    s1, s2 = p.segments
    assert np.allclose(s1[0, :2], c)
    assert np.allclose(s1[-1, :2], c + SPEC.slide_distance * u)
    # it comes down on the target from finger_clearance above its top, then presses and drags
    assert s1[0, 2] == pytest.approx(obs.target_height + SPEC.fingertip_radius + SPEC.finger_clearance)
    assert np.allclose(s1[1:, 2], obs.target_height + SPEC.fingertip_radius - SPEC.slide_press_depth)
    assert np.allclose(s1[1, :2], c)
    c2 = c + SPEC.slide_distance * u
    # The second segment starts behind the slid target by its extent along u, the finger's reach
    # and SLIDE_SHORTFALL (a drag that falls short), on the line, and keeps the reach from walls.
    from policies.primitives.slide import SLIDE_SHORTFALL

    ext = float(np.max((obs.target_hull - c) @ -u))
    assert 0.015 <= ext <= 0.015 * math.sqrt(2) + 1e-3
    reach = SPEC.fingertip_radius + SPEC.finger_clearance
    assert (s2[0, :2] - c2) @ u == pytest.approx(-(ext + reach + SLIDE_SHORTFALL))
    v = s2[0, :2] - c2
    assert abs(u[0] * v[1] - u[1] * v[0]) < 1e-9  # on the line through the centre
    assert np.all(np.abs(s2[0, :2]) <= 0.25 - reach + 1e-9)
    assert np.allclose(s2[-1, :2], c2 + SPEC.slide_push_distance * u)
    assert np.allclose(s2[:, 2], max(obs.target_height / 2, SPEC.fingertip_radius))


def test_slide_in_the_twin_comes_down_on_the_target_and_drags_it_with_a_grippy_finger():
    # Real physics: a target against the +x wall, slid by the primitive as the agent sends it.
    # Before the slide came down from above, its first segment started pressed into the target:
    # a collision at the push start, which ended the episode, every time.
    from hardware.sim.cell import CellSpec
    from hardware.sim.twin import Twin, TwinSettings
    from hardware.sim.fingertip import FingertipPusher
    from hardware.sim.scene import ObjectSpec, SceneSpec, yaw_quat
    from policies.twin_sensing import TwinTopViewSensor

    T = np.eye(4)
    T[:3, 3] = (0.4, 0.0, 0.0)
    half = (0.015, 0.015, 0.01)

    def drag(finger_friction):
        """The slide's first segment in a fresh twin: (result, how far the target moved, where it
        is, the twin, the pusher, the slide)."""
        tw = Twin(TwinSettings(CellSpec(T_base_table=T, size_x=0.5, size_y=0.5, walls=True), mode="fingertip"))
        tw.load(SceneSpec("custom", 0, [ObjectSpec("target", half, (0.25 - half[0] - 0.004, 0.06, half[2]),
                                                   yaw_quat(0.0), True, (0.9, 0.1, 0.1, 1))]))
        if finger_friction is not None:
            tw.world.model.geom_friction[tw.world.fingertip_geom, 0] = finger_friction
        obs = TwinTopViewSensor(tw, SPEC).observe()
        assert slide_valid(obs, SPEC)[0]
        p = slide(obs, SPEC)
        pusher = FingertipPusher(tw, force_limit=12.0)
        res = pusher.execute(p.segments[:1])
        after = tw.world.object_pose("target")[:3, 3]
        return res, float(np.linalg.norm(after[:2] - obs.target_xy)), after, tw, pusher, p

    res, moved, *_ = drag(0.5)
    assert not res.start_collision and res.max_force > 1.0  # it came down on the target
    # A finger with the boxes' friction (0.5, the table's too): pressing down raises the table's
    # grip on the box as much as the finger's, so the drag cannot move it (here: the 12 N press
    # limit stops it first). The twin's finger is a rubber tip (1.5): it drags the box most of
    # the 3 cm.
    assert moved < 0.005
    from hardware.sim.randomize import PLAIN_FINGER_FRICTION

    res, moved, after, tw, pusher, p = drag(None)
    assert tw.world.model.geom_friction[tw.world.fingertip_geom, 0] == PLAIN_FINGER_FRICTION
    assert not res.start_collision and not res.stopped_by_force
    assert 0.02 < moved < SPEC.slide_distance and after[2] == pytest.approx(half[2], abs=0.002)
    # The drag fell short of the 3 cm; the second segment still starts clear behind the target
    # (it used to come down on its back edge: a start collision) and pushes it on.
    res2 = pusher.execute(p.segments[1:])
    end = tw.world.object_pose("target")[:3, 3]
    assert not res2.start_collision
    assert float(np.linalg.norm(end[:2] - after[:2])) > 0.04


# -- singulation --------------------------------------------------------------------------------
@pytest.mark.parametrize("gap,expected", [(0.05, True), (0.01, False), (0.035, True), (0.025, False)])
def test_visual_singulated_gap(gap, expected):
    target = Box((0.0, 0.0), (0.015, 0.015, 0.01))
    near = obstacle((0.015 + gap + 0.02, 0.0), (0.02, 0.02, 0.01))
    far = obstacle((-0.15, 0.1), (0.02, 0.02, 0.01))
    s = visual_singulated(obs_of([target, near, far]), SPEC.d_sing)
    assert s.singulated is expected
    assert s.min_distance == pytest.approx(gap, abs=0.0015)
    singulated, dmin = s  # unpacks as a pair
    assert singulated is expected


def test_visual_singulated_no_obstacles_and_rendered():
    s = visual_singulated(obs_of([Box((0.0, 0.0), (0.015, 0.015, 0.01))]))
    assert s.singulated and math.isinf(s.min_distance)
    H, M = rasterize([Box((0.0, 0.0), (0.015, 0.015, 0.01))], GRID)
    r, c = GRID.xy_to_rc([0.02, 0.0])
    H[r, c : c + 2] = 0.01  # a two-cell depth speck next to the target is not an obstacle
    assert visual_singulated(observe(H, M, GRID, SPEC, walls=False)).singulated
    H[r - 2 : r + 3, c : c + 3] = 0.01  # a 15-cell one is
    assert not visual_singulated(observe(H, M, GRID, SPEC, walls=False)).singulated
    target = Box((0.02, -0.01), (0.015, 0.012, 0.01), 0.3)
    left = target.corners()[:, 0].min()  # the yawed target's -x extent
    for gap, expected in [(0.05, True), (0.01, False)]:
        other = obstacle((left - gap - 0.02, -0.01), (0.02, 0.02, 0.015))
        frame, T = render_rgbd([target, other], CameraSpec(pos=(0.1, 0.05, 0.66)))
        s = visual_singulated(observe_rgbd(frame, T, GRID, SPEC, walls=False))
        assert s.singulated is expected, s
        assert s.min_distance == pytest.approx(gap, abs=0.003)


# -- action spaces and Push ---------------------------------------------------------------------
def test_action_spaces():
    a = action_spaces(SPEC)
    pt, po, sl = a["push_target"], a["push_obstacle"], a["slide"]
    assert pt.names == ("theta", "d") and np.allclose(pt.low, [-math.pi, 0.02]) and np.allclose(pt.high, [math.pi, 0.10])
    assert po.names == ("theta",) and np.allclose(po.low, [-math.pi]) and np.allclose(po.high, [math.pi])
    assert sl.dim == 0
    assert pt.describe((math.pi / 6, 0.05)) == "theta=  30.0 deg d= 5.0 cm"
    assert np.allclose(pt.from_unit([-1, 1]), [-math.pi, 0.10])
    assert np.allclose(pt.to_unit(pt.from_unit([0.3, -0.2])), [0.3, -0.2])


def test_push_dataclass():
    seg = np.array([[0.0, 0.0, 0.01], [0.05, 0.0, 0.01]])
    p = Push("push_target", (0.0, 0.05), (seg,))
    assert np.allclose(p.p1, [0, 0]) and np.allclose(p.p2, [0.05, 0]) and p.height == 0.01
    with pytest.raises(ValueError):
        p.segments[0][0, 0] = 1.0
    with pytest.raises(ValueError):
        Push("slide", (), (np.zeros((1, 3)),))
    assert not Invalid("slide", "no walls")
