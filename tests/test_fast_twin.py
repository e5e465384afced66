"""The fast twin: scene generation decides exactly as before (placement, visibility, already
singulated), the settling end condition, the fingertip mode's own physics step, and the
bench's headline figures."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hardware.sim.cell import CellSpec
from hardware.sim.twin import Twin, TwinSettings
from hardware.sim import scenes
from hardware.sim.fingertip import FingertipPusher
from hardware.sim.ground_truth import footprint, ground_truth, polygon_distance
from hardware.sim.raycast import RayGrid, raycast_heightmap
from hardware.sim.scene import ObjectSpec, SceneSpec, yaw_quat
from hardware.sim.world import STILL_CHECK_S, STILL_CHECKS, STILL_SPEED


def _cell(walls=False):
    T = np.eye(4)
    T[:3, 3] = (0.4, 0.0, 0.0)
    return CellSpec(T_base_table=T, size_x=0.5, size_y=0.5, walls=walls)


def _reference_place(rng, target_xy, target_len, sizes, half_x, half_y):
    """The placement as it was written first (one candidate at a time, every footprint
    against every placed one): the fast placement must give exactly its answer."""
    placed, polys = [], []
    for half in sizes:
        r0 = rng.exponential(0.01) + target_len + half[0]
        r, a = r0, rng.uniform(-np.pi, np.pi)
        yaw = rng.uniform(-np.pi, np.pi)
        c, s = np.cos(yaw), np.sin(yaw)
        tries = 0
        while tries < 20:
            xy = target_xy + r * np.array([np.cos(a), np.sin(a)])
            if abs(xy[0]) > half_x - half[0] or abs(xy[1]) > half_y - half[0]:
                r, a = r0, rng.uniform(-np.pi, np.pi)
                tries += 1
                continue
            T = np.eye(4)
            T[:2, :2] = [[c, -s], [s, c]]
            T[:2, 3] = xy
            poly = footprint(T, half)
            if all(polygon_distance(poly, p) > 0.0005 for p in polys):
                placed.append((xy, yaw, half))
                polys.append(poly)
                break
            r += 0.002
    return placed


@pytest.mark.parametrize("env", ["env1", "env2"])
def test_placement_is_exactly_the_one_candidate_at_a_time_placement(env):
    for seed in range(12):
        draws = np.random.default_rng([seed, 99])
        target_len = float(draws.uniform(0.01, 0.03))
        target_xy = draws.uniform(-0.05, 0.05, size=2)
        sizes = scenes._draw_obstacles(env, draws, float(draws.uniform(0.005, 0.02)), 0.005)
        # A small table as well, so directions run off it and are drawn again.
        half = 0.25 if seed % 3 else 0.09
        a, b = np.random.default_rng(seed), np.random.default_rng(seed)
        fast = scenes._place(a, target_xy, target_len, sizes, half, half)
        ref = _reference_place(b, target_xy, target_len, sizes, half, half)
        assert len(fast) == len(ref)
        for (xy, yaw, h), (xy0, yaw0, h0) in zip(fast, ref):
            assert tuple(xy) == tuple(xy0) and yaw == yaw0 and h == h0
        assert a.random() == b.random()  # the same draws were taken


def test_clearance_decision_matches_the_footprint_distance_at_the_threshold():
    rng = np.random.default_rng(3)
    checked = near = 0
    for _ in range(120):
        h1 = (*rng.uniform(0.01, 0.03, 2), 0.01)
        h2 = (*rng.uniform(0.01, 0.03, 2), 0.01)
        y1, y2 = rng.uniform(-np.pi, np.pi, 2)
        c1, s1, c2, s2 = np.cos(y1), np.sin(y1), np.cos(y2), np.sin(y2)
        T1, T2 = np.eye(4), np.eye(4)
        T1[:2, :2] = [[c1, -s1], [s1, c1]]
        T2[:2, :2] = [[c2, -s2], [s2, c2]]
        direction = rng.uniform(-np.pi, np.pi)
        u = np.array([np.cos(direction), np.sin(direction)])
        T2[:2, 3] = 0.05 * u
        # Slide the second box along u until the footprint gap is the clearance (bisection),
        # then test just around it: the corner test and the exact fallback both decide.
        lo, hi = 0.0, 0.2
        for _ in range(45):
            mid = 0.5 * (lo + hi)
            T2[:2, 3] = mid * u
            if polygon_distance(footprint(T1, h1), footprint(T2, h2)) > scenes.CLEARANCE:
                hi = mid
            else:
                lo = mid
        for offset in (-1e-6, -1e-9, 0.0, 1e-9, 1e-6, 1e-4, -1e-4):
            T2[:2, 3] = (hi + offset) * u
            done = scenes._Placed()
            done.add(T1[:2, 3], c1, s1, h1, T1)
            xy = T2[:2, 3].copy()
            lower, upper = done.bounds(xy[None], c2, s2, h2)
            exact = polygon_distance(footprint(T2, h2), footprint(T1, h1)) > scenes.CLEARANCE
            fast = not bool(np.any(upper[0] < scenes.CLEARANCE - scenes._DECISION_MARGIN)) and \
                done.clear(xy, c2, s2, h2, T2, lower[0])
            assert fast == exact
            checked += 1
            near += abs(offset) <= 1e-9
    assert checked == 840 and near == 360


def test_the_compiled_footprint_distance_is_the_numpy_one():
    rng = np.random.default_rng(5)
    kinds = set()
    for _ in range(400):
        def rect(spread):
            yaw = rng.uniform(-np.pi, np.pi)
            return scenes._rect(rng.uniform(-spread, spread, 2), np.cos(yaw), np.sin(yaw), rng.uniform(0.005, 0.03, 2))
        spread = rng.choice([0.01, 0.05, 0.1])  # overlapping, touching and far apart
        a, rects = rect(spread), np.stack([rect(spread) for _ in range(int(rng.integers(1, 14)))])
        fast, ref = scenes._rect_distances(a, rects), scenes._rect_distances_numpy(a, rects)
        assert fast.shape == ref.shape and np.allclose(fast, ref, rtol=0, atol=1e-15)
        kinds |= {"overlap" if d == 0 else "apart" for d in ref}
    # A corner exactly on an edge: 0 both ways, and a box 1 cm to the side of another.
    a = scenes._rect((0.0, 0.0), 1.0, 0.0, (0.01, 0.01))
    b = np.stack([scenes._rect((0.02, 0.0), 1.0, 0.0, (0.01, 0.01)), scenes._rect((0.03, 0.0), 1.0, 0.0, (0.01, 0.01))])
    assert np.allclose(scenes._rect_distances(a, b), [0.0, 0.01], atol=1e-15)
    assert kinds == {"overlap", "apart"}


def test_dropped_objects_do_not_count_in_the_scene_checks():
    """The checks run in the settled world with the dropped objects moved away: the accepted
    scene's own world gives the same target pixels (to a ray at an edge) and is not singulated."""
    cell = _cell()
    settings = scenes.GeneratorSettings(timestep=0.004)
    found = 0
    for seed in range(80):
        scene = scenes.generate_scene("env1", seed, cell, settings)
        if not scene.info["removed"]:
            continue
        w = _load(scene, cell)
        t = w.object_pose(w.target_name)[:2, 3]
        grid = RayGrid.square(center=tuple(t), half_extent=0.06, pixel=0.0012)
        _, gid = raycast_heightmap(w, grid)
        assert abs(int((gid == w.target_geom).sum()) - scene.info["target_pixels"]) <= 1
        halves = {o.name: o.half_size for o in scene.objects}
        assert not ground_truth(w.poses(), halves, "target", cell.half_x, cell.half_y, 0.03).singulated
        found += 1
        if found == 3:
            break
    assert found == 3


def _load(scene, cell=None):
    return Twin(TwinSettings(cell or _cell(), mode="fingertip")).load(scene)


def test_target_pixels_are_the_full_raycast_count():
    cell = _cell()
    worlds = [_load(scenes.generate_scene("env1", s, cell), cell) for s in range(4)]
    # An obstacle lying across the target hides part of it.
    half = (0.02, 0.015, 0.01)
    worlds.append(_load(SceneSpec("custom", 0, [
        ObjectSpec("target", half, (0.0, 0.0, 0.01), yaw_quat(0.4), True),
        ObjectSpec("obstacle_0", (0.03, 0.005, 0.005), (0.005, 0.0, 0.025), yaw_quat(1.0)),
    ])))
    for w in worlds:
        t = w.object_pose(w.target_name)[:2, 3]
        grid = RayGrid.square(center=tuple(t), half_extent=0.06, pixel=0.0012)
        _, gid = raycast_heightmap(w, grid)
        assert scenes._target_pixels(w, grid) == int((gid == w.target_geom).sum()) > 0


def test_already_singulated_shortcut_is_the_ground_truth():
    cell = _cell()
    rng = np.random.default_rng(0)
    answers = set()
    for seed in range(3):
        scene = scenes.generate_scene("env1", seed, cell)
        w = _load(scene, cell)
        halves = {o.name: o.half_size for o in scene.objects}
        base = w.poses()
        for _ in range(60):
            poses = {}
            spread = rng.uniform(1.0, 3.0)  # pull the clutter apart by a random factor
            for n, T in base.items():
                T = T.copy()
                if n != "target":
                    T[:2, 3] = base["target"][:2, 3] + spread * (T[:2, 3] - base["target"][:2, 3])
                    if rng.random() < 0.1:
                        T[:3, :3] = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]]) @ T[:3, :3]  # on its side
                    if rng.random() < 0.05:
                        T[0, 3] = 0.5  # off the table
                poses[n] = T
            gt = ground_truth(poses, halves, "target", cell.half_x, cell.half_y, 0.03)
            fast = scenes._singulated(poses, halves, "target", cell.half_x, cell.half_y, 0.03)
            assert fast == gt.singulated
            answers.add(fast)
    assert answers == {True, False}


def _lone_box(xy=(0.0, 0.0), yaw=0.0, half=(0.015, 0.015, 0.01)):
    return SceneSpec("custom", 0, [ObjectSpec("target", half, (*xy, half[2]), yaw_quat(yaw), True)])


def test_settling_ends_when_nothing_moves_for_two_checks():
    w = _load(_lone_box())
    w.settle_still(0.5)  # come to rest on the table
    # At rest it takes exactly the checks, and no longer.
    assert w.settle_still(0.5) == pytest.approx(STILL_CHECKS * STILL_CHECK_S)  # 2 ms steps: 5 per check
    # A box spinning in place: its centre is still, its corners are not. settle (centre
    # speed only) would stop at its first check; settle_still waits until the spin is gone.
    b = w.object_dadr["target"]
    w.data.qvel[b + 5] = 3.0  # rad/s about z
    assert w.object_speed() < STILL_SPEED < w.point_speed()
    spent = w.settle_still(0.5)
    assert STILL_CHECKS * STILL_CHECK_S < spent < 0.5
    assert w.point_speed() < STILL_SPEED
    # What it stopped on is still: another half second moves it by much less than a pixel.
    p = w.object_pose("target")[:3, 3].copy()
    w.step(int(0.5 / w.model.opt.timestep))
    assert np.linalg.norm(w.object_pose("target")[:3, 3] - p) < 1e-4


def test_settling_stops_at_the_limit_while_something_still_moves():
    w = _load(_lone_box(xy=(0.2, 0.0)))
    w.data.qvel[w.object_dadr["target"]] = 1.5  # slides off the edge and falls
    assert w.settle_still(0.2) == pytest.approx(0.2)
    assert w.point_speed() > STILL_SPEED


@pytest.mark.parametrize("dt", [0.002, 0.004])
def test_a_push_takes_its_length_at_push_speed_then_the_hold_then_settling(dt):
    tw = Twin(TwinSettings(_cell(), mode="fingertip", timestep=dt))
    tw.load(_lone_box(half=(0.015, 0.015, 0.01)))
    seg = np.array([[-0.04, 0.0, 0.01], [0.06, 0.0, 0.01]])
    res = FingertipPusher(tw).execute([seg])
    p1 = tw.world.object_pose("target")[:3, 3]
    # The finger ends 0.06 past the centre; the box's near face was at -0.015.
    assert 0.06 < p1[0] < 0.085 and abs(p1[1]) < 0.01
    push = np.ceil(0.1 / (0.1 * dt) - 1e-9) * dt
    hold = round(0.05 / dt) * dt
    settle = res.sim_time - push - hold
    assert STILL_CHECKS * round(STILL_CHECK_S / dt) * dt - 1e-9 <= settle <= 0.5 + 1e-9
    assert tw.world.point_speed() < STILL_SPEED or settle == pytest.approx(0.5)


def test_the_same_push_at_1_2_and_4_ms_moves_the_box_alike():
    """A straight push agrees to a fraction of a millimetre; a push that turns (sliding
    contact) within a few millimetres and degrees, where 1 ms (the paper's step) and 2 ms
    already differ by about a millimetre. Table I rows at both steps: the report of 8/9."""
    ends = {}
    for dt in (0.001, 0.002, 0.004):
        for name, seg in (("straight", [[-0.04, 0.0, 0.01], [0.06, 0.0, 0.01]]),
                          ("turn", [[-0.05, 0.005, 0.01], [0.03, 0.005, 0.01], [0.05, 0.03, 0.01]])):
            tw = Twin(TwinSettings(_cell(), mode="fingertip", timestep=dt))
            tw.load(_lone_box(yaw=0.3 if name == "turn" else 0.0, half=(0.02, 0.012, 0.01)))
            FingertipPusher(tw).execute([np.array(seg)])
            T = tw.world.object_pose("target")
            ends[name, dt] = (T[:2, 3].copy(), np.degrees(np.arctan2(T[1, 0], T[0, 0])))
    for dt in (0.001, 0.004):
        assert np.linalg.norm(ends["straight", dt][0] - ends["straight", 0.002][0]) < 3e-4
        assert abs(ends["straight", dt][1] - ends["straight", 0.002][1]) < 0.5
        assert np.linalg.norm(ends["turn", dt][0] - ends["turn", 0.002][0]) < 4e-3
        assert abs(ends["turn", dt][1] - ends["turn", 0.002][1]) < 4.0


def test_fingertip_twin_has_its_own_step_and_scenes_do_not_depend_on_the_mode(cfg):
    from tso_app.cell import make_twin

    finger, arm = make_twin(cfg, "fingertip"), make_twin(cfg, "arm")
    assert finger.settings.timestep == cfg.sim.fingertip_timestep
    assert arm.settings.timestep == cfg.sim.timestep
    assert finger.settings.generator.timestep == arm.settings.generator.timestep == cfg.sim.scene_timestep
    a, b = finger.new_scene("env1", 5), arm.new_scene("env1", 5)
    assert a.to_json() == b.to_json()
    assert finger.world.model.opt.timestep == cfg.sim.fingertip_timestep


def test_bench_json_has_the_headline_figures_at_the_top(monkeypatch, capsys):
    from tso_app.evaluation import bench
    from tso_app.cli import main

    monkeypatch.setitem(bench.SUITES, "scenes", lambda cfg: {"env1": {"median_ms": 12.5}, "env2": {"median_ms": 9.0}})
    monkeypatch.setitem(bench.SUITES, "fingertip", lambda cfg: {"pushes_per_s": 41.0, "push_wall_ms": 24.4})
    assert main(["bench", "scenes", "fingertip", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["scene_ms_median"] == 12.5 and out["fingertip_pushes_per_s"] == 41.0
    assert out["scenes"]["env2"]["median_ms"] == 9.0 and out["fingertip"]["push_wall_ms"] == 24.4


def test_bench_decision_suite_times_every_stage_and_the_parts_add_up(cfg):
    from tso_app.evaluation import bench

    res = bench.decision(cfg, scenes=2, repeats=2)
    for stage in bench.DECISION_STAGES + ("capture",):
        assert res[stage]["n"] > 0 and res[stage]["median_ms"] > 0, stage
    assert res["refused"] == 0 and res["invalid"] == 0
    # The whole decision is no shorter than the perception + policy part or the plan on its own.
    assert res["decision"]["median_ms"] >= res["perception_policy"]["median_ms"]
    assert res["decision"]["median_ms"] >= res["plan"]["median_ms"]
    assert 0 < res["ik_ms_per_waypoint"] < res["ik_plan"]["median_ms"]
    top = bench.headline({"decision": res})
    assert top["decision_ms_median"] == res["decision"]["median_ms"]
    assert top["ik_ms_per_waypoint"] == res["ik_ms_per_waypoint"] and top["peak_rss_mb"] > 0
