"""Randomisation of the twin (--randomize): the plain twin unchanged, seeded draws in the
records, shapes with their true geometry, the D415 noise model, the believed vs true camera,
the finger's errors, the training and Table I wiring, the per-factor sweep."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math

import mujoco
import numpy as np
import pytest

from hardware.sim import depth_noise as dn
from hardware.sim.randomize import ContactDraw, RandomizationRanges, draw_episode, neutral
from hardware.sim.scene import ObjectSpec, SceneSpec
from hardware.sim.shapes import SHAPES, make_shape
from tso_app import cell
from tso_app.cli import main

# What the plain twin gives (the frozen twin of issue 11: scenes generated at the 4 ms step,
# commit after b7422d8 on this machine): sha256 of scene.to_json() and of the model XML; and
# the first episodes of two rows.
PLAIN_SCENES = {
    "env1/0": "ecfe4141885dab686d5ea569a645a67b01f1e295bb76852a0b64b7e9f2022dd7",
    "env1/1": "62f06833eaeb74e63862dc1127ba882d6f0cb0873ba4a4c03dcf5e642605154e",
    "env1/7": "fb66721cee43ccf2c28c9e14db2678499033146d91db17f814e7f771ec3ca4d0",
    "env2/0": "be66fdc98be5989f8204ccc0fe44581cba705885712b7cb54dccb727a77ea49e",
    "env2/7": "3771395dd39c298d50fa9cf4b7e280a0e79be7d7352ec8ee24275c30bd09ded5",
    "env3/0": "c1adac1b594f9601de9bb0c52f64a71998aaf37deffa4ba80b0e5971710061be",
    "env3/1": "b5bda200d1af26afd8cd4686ae4d07a9f5da31e34ae28d16637ac9eae66a94b0",
}
PLAIN_XML = {"fingertip": "27be330cb3183ffe3185fc6431c6c275f317ae71a43f891ee7d0d73d202b092c",
             "arm": "647d2055ab229a49ab6d0fffa9652d111d0022e8cd238235b6f37483d4c5a2da"}
# The scenes of the twin before it (the 2 ms scene step, commit 8670af6 to b7422d8), which
# `--set sim.scene_timestep=0.002` still gives: the rows measured on it can be reproduced.
SCENES_2MS = {
    "env1/0": "c2ac0c19096521a3eb643faf8c6e3110de1ceeae9c9d19cabd188c3bdcadb30b",
    "env2/7": "4f24d5ad4f7e4cf24203a39b0483ee06c377fdc5fdf82c17d2af28f76d0a938a",
    "env3/1": "1c56842b74db63e282e8c3ae592e79e77abdbc18f18ecdc62225c4c4f61c9f85",
}
# The first 4 episodes of env1 seed 0 on the plain twin (fingertip mode): the shipped tso-env1
# bundle and the random baseline.
PLAIN_ROWS = {
    "tso": [(3, "singulated", 0.03886871268948874), (7, "singulated", 0.06269014577159805),
            (4, "singulated", 0.04760772891090364), (6, "singulated", 0.0786878592970307)],
    "random": [(13, "singulated", 0.038774172080923645), (6, "singulated", 0.0744553844715737),
               (11, "singulated", 0.0883763216924942), (11, "fell", 0.0017287192746819314)],
}


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def _twin(cfg, randomize, mode="fingertip", env="env1"):
    return cell.make_twin(cfg, mode, env, randomize)


# -- the plain twin is what it was ---------------------------------------------------------------
def test_randomize_none_gives_the_plain_scenes_models_and_rows_bit_for_bit(cfg, tmp_path, capsys):
    for key, sha in PLAIN_SCENES.items():
        env, seed = key.split("/")
        twin = _twin(cfg, "none", env=env)
        assert _sha(twin.new_scene(env, int(seed)).to_json()) == sha, key
        assert twin.draw is None and twin.draw_record() is None
    for mode, sha in PLAIN_XML.items():
        twin = _twin(cfg, "none", mode=mode)
        twin.new_scene("env1", 0)
        assert _sha(twin.world.xml) == sha, mode
    from tso_app.evaluation.evaluate import EvalJob, evaluate

    # The rows: "none" runs draw nothing, and give the episodes pinned below (actions, outcome,
    # ground-truth nearest obstacle in m, episode by episode; measured once with this code, on
    # the development machine, the same x86-64 kind as CI's). MuJoCo's contact solver can differ in the last bits from one
    # CPU to another (on one other machine an episode of these rows once took 7 actions
    # instead of 5): a mismatch on a new CPU alone is a reason to re-measure, not to loosen.
    rows = {}
    for policy, baseline in (("policies/exported/tso-env1", None), (None, "random")):
        job = EvalJob(cfg, "env1", 0, "fingertip", policy, baseline, cfg.episode.max_steps, None, "tso", "none")
        first = evaluate(job, 4, 1)[0]
        got = [(e["actions"], e["outcome"], e["ground_truth_nearest_obstacle"]) for e in first]
        want = PLAIN_ROWS[baseline or "tso"]
        assert [g[:2] for g in got] == [w[:2] for w in want], baseline
        assert [g[2] for g in got] == pytest.approx([w[2] for w in want], abs=1e-9), baseline
        assert all("randomization" not in e for e in first)
        rows[baseline or "tso"] = first
    # The same row through the CLI's table, with --randomize none said out loud.
    assert main(["table", "--rows", "TSO/env1", "--episodes", "4", "--randomize", "none", "--json"]) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["rows"][0]
    wins = [e["actions"] for e in rows["tso"] if e["outcome"] == "singulated"]
    assert row["success_rate"] == len(wins) / 4 and row["randomize"] == "none"
    assert row["mean_actions"] == pytest.approx(sum(wins) / len(wins))


def test_the_2ms_scene_step_still_gives_the_earlier_twins_scenes(cfg):
    old = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"scene_timestep": 0.002})})
    for key, sha in SCENES_2MS.items():
        env, seed = key.split("/")
        assert _sha(_twin(old, "none", env=env).new_scene(env, int(seed)).to_json()) == sha, key
        assert _sha(_twin(cfg, "none", env=env).new_scene(env, int(seed)).to_json()) == PLAIN_SCENES[key], key


def test_the_neutral_profile_draws_but_changes_no_scene(cfg):
    """Every factor on the plain twin's value: the same objects where they were (to a micrometre:
    a randomised scene settles a little longer), so the machinery itself (priorities, explicit
    friction, the objects' own stream) moves nothing."""
    for seed in (0, 3):
        plain, neut = _twin(cfg, "none").new_scene("env1", seed), _twin(cfg, neutral()).new_scene("env1", seed)
        assert [(o.name, o.half_size, o.mass) for o in plain.objects] == [(o.name, o.half_size, o.mass) for o in neut.objects]
        for a, b in zip(plain.objects, neut.objects):
            assert np.allclose(a.pos, b.pos, atol=1e-6) and np.allclose(a.quat, b.quat, atol=1e-5)


def test_the_twins_finger_is_a_rubber_tip_plain_neutral_or_in_either_mode_and_draws_may_change_it(cfg):
    """The plain finger's friction (PLAIN_FINGER_FRICTION, above the objects' and the table's, so
    slide can drag) in both modes; the neutral profile keeps it; the config's profiles draw the
    finger from their friction range as they always did; a range of its own is checked."""
    from hardware.sim.randomize import PLAIN_FINGER_FRICTION, PLAIN_FRICTION

    assert PLAIN_FINGER_FRICTION > PLAIN_FRICTION[0]
    for mode in ("fingertip", "arm"):
        tw = _twin(cfg, "none", mode=mode)
        tw.new_scene("env1", 0)
        w = tw.world
        assert w.model.geom_friction[w.fingertip_geom, 0] == PLAIN_FINGER_FRICTION, mode
        assert w.model.geom_friction[w.table_geom, 0] == PLAIN_FRICTION[0], mode
    tw = _twin(cfg, neutral())
    tw.new_scene("env1", 0)
    assert tw.world.model.geom_friction[tw.world.fingertip_geom, 0] == PLAIN_FINGER_FRICTION
    r = cell.randomization(cfg, "eval")
    assert r.finger_friction is None
    d = draw_episode(r, "env1", 0, 5)
    assert r.friction[0] <= d.contact.finger_friction <= r.friction[1]
    own = draw_episode(r.with_values(finger_friction=0.9), "env1", 0, 5)
    # its own range takes the finger's draw, and nothing else moves
    assert own.contact == dataclasses.replace(d.contact, finger_friction=0.9)
    assert dataclasses.replace(own, contact=d.contact) == d
    with pytest.raises(ValueError, match="finger_friction"):
        neutral().with_values(finger_friction=(1.0, float("nan")))
    with pytest.raises(ValueError, match="finger_friction"):
        neutral().with_values(finger_friction=3.0)


# -- draws -----------------------------------------------------------------------------------------
def test_draws_are_seeded_within_their_ranges_and_recorded(cfg):
    r = cell.randomization(cfg, "eval")
    a, b = draw_episode(r, "env1", 0, 5), draw_episode(r, "env1", 0, 5)
    assert a == b and draw_episode(r, "env1", 0, 6) != a
    for seed in range(20):
        d = draw_episode(r, "env1", 0, seed)
        assert r.friction[0] <= d.contact.table_friction <= r.friction[1]
        assert r.push_speed_scale[0] <= d.push_speed_scale <= r.push_speed_scale[1]
        assert r.push_offset[0] <= abs(d.push_offset) <= r.push_offset[1]
        T = d.T_camera_offset
        assert np.linalg.norm(T[:3, 3]) <= r.camera_offset[1] + 1e-12
        assert math.acos((np.trace(T[:3, :3]) - 1) / 2) <= r.camera_rotation[1] + 1e-9
        assert abs(d.focal_scale - 1) <= r.focal_error[1] + 1e-12
    twin = _twin(cfg, "eval")
    s1, rec1 = twin.new_scene("env1", 4).to_json(), json.dumps(twin.draw_record())
    s2, rec2 = twin.new_scene("env1", 4).to_json(), json.dumps(twin.draw_record())
    assert s1 == s2 and rec1 == rec2
    rec = twin.draw_record()
    assert rec["seed"] == 4 and rec["profile"] == "eval" and len(rec["objects"]) == len(twin.scene.objects)
    for o in rec["objects"]:
        assert r.mass[0] <= o["mass"] <= r.mass[1] and r.friction[0] <= o["friction"] <= r.friction[1]


def test_ranges_refuse_disordered_or_out_of_bounds_values():
    with pytest.raises(ValueError, match="low must be <= high"):
        neutral().with_values(friction=(1.0, 0.3))
    with pytest.raises(ValueError, match="must lie within"):
        neutral().with_values(mass=(0.0, 0.1))
    with pytest.raises(ValueError, match="shapes"):
        neutral().with_values(shapes=("box", "sphere"))
    with pytest.raises(ValueError, match="finite"):
        neutral().with_values(light_scale=(1.0, float("nan")))


@pytest.mark.parametrize("old,new,message", [
    ('friction = [0.3, 1.0]               # sliding', 'friction = [1.0, 0.3]  #',
     "[randomize_train] friction = [1.0, 0.3]: must be [low, high] with low <= high"),
    ('mass_kg = [0.02, 0.2]               # each', 'mass_kg = [0.0, 0.2]  #',
     "[randomize_train] mass_kg = [0.0, 0.2]: must lie within [0.005, 1]"),
    ('camera_rotation_deg = [0.0, 0.3]    # rotation', 'camera_rotation_deg = [0.0, 5.0]  #',
     "[randomize_train] camera_rotation_deg = [0.0, 5.0]: must lie within [0, 3]"),
    ('shapes = ["box", "cylinder", "capsule", "ellipsoid"]', 'shapes = []',
     "[randomize_train] shapes = []: must name at least one shape family"),
    ('shapes = ["box", "cylinder", "capsule", "ellipsoid"]', 'shapes = ["box", "sphere"]',
     '[randomize_train] shapes[1] = "sphere": must be one of "box", "cylinder", "capsule", "ellipsoid", "convex", '
     '"L", "T"'),
    ('light_scale = [0.8, 1.2]', 'light_scale = [0.8, nan]',
     "[randomize_train] light_scale[1] = nan: must be a finite number (not nan or inf)"),
])
def test_a_bad_randomize_key_is_one_line_exit_2_naming_it(config_file, capsys, old, new, message):
    path = config_file(old, new)
    assert main(["eval", "--config", str(path), "--randomize", "train", "--episodes", "1"]) == 2
    assert capsys.readouterr().err == f"{path}: {message}\n"


# -- shapes ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("family", SHAPES)
def test_every_shape_family_rests_inside_its_bounding_box_with_its_mass(cfg, family):
    rng = np.random.default_rng(3)
    shape = make_shape(family, (0.03, 0.02, 0.015), rng)
    half = shape.half_size
    obj = ObjectSpec("obstacle_0", half, (0.0, 0.06, half[2] + 0.0005), (1.0, 0, 0, 0), False, (0.2, 0.4, 0.8, 1),
                     0.123, family, shape.parts, 0.6)
    target = ObjectSpec("target", (0.01, 0.01, 0.01), (0.0, -0.05, 0.0105), (1.0, 0, 0, 0), True)
    twin = _twin(cfg, neutral())
    twin.load(SceneSpec("env1", 0, [target, obj]), draw_episode(neutral(), "env1", 0, 0))
    w = twin.world
    b = w.object_body["obstacle_0"]
    assert w.model.body_mass[b] == pytest.approx(0.123, rel=1e-6)
    mujoco.mj_forward(w.model, w.data)
    m, d = w.model, w.data
    Rb = d.xmat[b].reshape(3, 3)
    for g in w.object_geoms["obstacle_0"]:  # every part within the bounding box (body frame)
        R, c = Rb.T @ d.geom_xmat[g].reshape(3, 3), Rb.T @ (d.geom_xpos[g] - d.xpos[b])
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            k = m.geom_dataid[g]
            v = m.mesh_vert[m.mesh_vertadr[k]:m.mesh_vertadr[k] + m.mesh_vertnum[k]] @ R.T + c
            ext = np.abs(v).max(axis=0)
        else:
            ext = np.abs(R) @ m.geom_aabb[g][3:] + np.abs(c + R @ m.geom_aabb[g][:3])
        assert np.all(ext <= np.asarray(half) + 1e-4), (family, ext, half)
    w.settle_still(1.0)
    T = w.object_pose("obstacle_0")
    assert w.object_point_speeds()["obstacle_0"] < 0.005 and T[2, 2] > 0.99  # at rest, upright
    assert T[2, 3] == pytest.approx(half[2], abs=1.5e-3)  # resting on its bottom


def test_shape_scenes_measure_true_geometry_not_bounding_footprints(cfg):
    """A standing cylinder diagonally off a box's corner: the footprint of its bounding square
    is 14.1 mm away, the cylinder itself 18.3 mm."""
    cyl = make_shape("cylinder", (0.01, 0.01, 0.01), np.random.default_rng(0))
    while cyl.parts[0]["quat"][0] != 1.0:  # the standing one
        cyl = make_shape("cylinder", (0.01, 0.01, 0.01), np.random.default_rng(len(cyl.parts) + 1))
    target = ObjectSpec("target", (0.01, 0.01, 0.01), (0.0, 0.0, 0.01), (1.0, 0, 0, 0), True)
    obs = ObjectSpec("obstacle_0", cyl.half_size, (0.03, 0.03, 0.01), (1.0, 0, 0, 0), False, shape="cylinder",
                     parts=cyl.parts)
    twin = _twin(cfg, "none")
    twin.load(SceneSpec("env1", 0, [target, obs]))
    gt = twin.ground_truth(0.03)
    assert gt.obstacle_distances["obstacle_0"] == pytest.approx(math.hypot(0.02, 0.02) - 0.01, abs=2e-4)


def test_eval_scenes_have_household_shapes_that_stay_put_and_a_red_one_part_target(cfg):
    twin = _twin(cfg, "eval")
    families = set()
    for seed in range(4):
        scene = twin.new_scene("env1", seed)
        families |= {o.shape for o in scene.obstacles}
        assert scene.target.shape in ("box", "cylinder", "capsule", "ellipsoid", "convex")
        assert len(twin.world.object_geoms["target"]) == 1
        r, g, b, _ = scene.target.rgba
        assert r > 0.6 and g < 0.25 and b < 0.25
        assert max(twin.world.object_point_speeds().values()) < 0.005
        gt = twin.ground_truth(cfg.episode.d_sing)
        assert not gt.singulated and not gt.target_fell
    assert len(families) >= 5


def test_the_boxes_top_view_refuses_shapes(cfg):
    from hardware.sim.box_heightmap import world_box_heightmap
    from hardware.sim.raycast import RayGrid

    twin = _twin(cfg, "eval")
    twin.new_scene("env1", 0)
    with pytest.raises(ValueError, match="boxes only"):
        world_box_heightmap(twin.world, RayGrid.square((0, 0), 0.05, 0.0012))


def test_full_state_encodes_shapes_by_their_bounding_boxes(cfg):
    from policies.full_state import FULL_STATE_DIM, PER_OBJECT, full_state_from_twin

    twin = _twin(cfg, "eval")
    twin.new_scene("env1", 2)
    fs = full_state_from_twin(twin, cell.feature_spec(cfg))
    assert fs.shape == (FULL_STATE_DIM,) and np.isfinite(fs).all()
    assert fs[PER_OBJECT - 1] == 1.0 and fs[2 * PER_OBJECT - 1] == 1.0  # the target and an obstacle present
    top = twin.scene.target.half_size[2] * 2
    assert fs[PER_OBJECT - 2] * 0.04 == pytest.approx(top, abs=2e-3)


# -- the D415 model ------------------------------------------------------------------------------------
def test_depth_noise_grows_with_the_square_of_distance_and_is_quantised():
    rng = np.random.default_rng(0)
    grey = np.full((200, 200, 3), 128, np.uint8)
    for z in (0.5, 1.0):
        depth = np.full((200, 200), z, np.float32)
        out = dn.DepthNoise(1.0).apply(depth, grey, 600.0, rng)
        err = out[out > 0] - z
        want = math.hypot(dn.RMS_AT_1M * z * z, dn.DEPTH_UNIT_M / math.sqrt(12))
        assert err.std() == pytest.approx(want, rel=0.1) and abs(err.mean()) < 2e-4
        assert np.allclose(out / dn.DEPTH_UNIT_M, np.round(out / dn.DEPTH_UNIT_M), atol=1e-3)
    big = dn.DepthNoise(3.0).apply(np.ones((200, 200), np.float32), grey, 600.0, rng)
    assert big.std() == pytest.approx(3 * dn.RMS_AT_1M, rel=0.1)
    depth = np.full((50, 50), 0.7, np.float32)
    assert np.array_equal(dn.DepthNoise(0.0).apply(depth, grey[:50, :50], 600.0, rng), depth)


def test_stereo_shadow_edges_flying_pixels_and_dark_holes():
    rng = np.random.default_rng(1)
    fx, z_far, z_near = 900.0, 0.70, 0.64
    depth = np.full((100, 200), z_far, np.float32)
    depth[:, 100:] = z_near  # a nearer block on the image's right
    shadow = dn.stereo_shadow(depth, fx)
    width = fx * dn.D415_BASELINE_M * (1 / z_near - 1 / z_far)  # ~6.6 px
    cols = np.nonzero(shadow[50])[0]
    assert cols.max() == 99 and len(cols) == int(math.floor(width)) and not shadow[:, 100:].any()
    grey = np.full((100, 200, 3), 128, np.uint8)
    out = dn.DepthNoise(1.0).apply(depth, grey, fx, rng)
    edge = out[:, 100:103]
    flying = (edge > z_near + 0.005) & (edge < z_far - 0.005)
    assert (edge == 0).mean() > 0.05 and flying.mean() > 0.05  # holes and mixed depths at the edge
    assert (out[:, 150:] == 0).mean() == 0  # nothing missing on a plain bright surface
    dark = grey.copy()
    dark[:, :50] = 5
    holes = dn.DepthNoise(1.0).apply(np.full((100, 200), z_far, np.float32), dark, fx, rng) == 0
    p = dn.DARK_HOLE_P * (dn.DARK_LUMA - 5 / 255) / dn.DARK_LUMA
    assert holes[:, :50].mean() == pytest.approx(p, abs=0.1) and not holes[:, 60:].any()


# -- the camera the app believes in, and the finger --------------------------------------------------
def test_the_true_camera_and_its_reported_intrinsics_are_off_by_the_draw(cfg):
    from hardware.sim.camera import TwinCamera, camera_pose, rendered_intrinsics

    r = neutral().with_values(camera_offset=0.002, focal_error=0.004, principal_point_error=1.5)
    twin = _twin(cfg, r)
    twin.new_scene("env1", 0)
    cam = TwinCamera(twin, cell.twin_camera_settings(cfg, "overhead"))
    frame = cam.capture()
    believed = cell.overhead_calibration(cfg).T_base_camera
    m, d = twin.world.model, twin.world.data
    cam_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "overhead")
    true = camera_pose(m, d, cam_id)
    assert np.linalg.norm(true[:3, 3] - believed[:3, 3]) == pytest.approx(0.002, abs=1e-5)
    K = rendered_intrinsics(m, cam_id, 640, 480)
    assert abs(frame.intrinsics.fx / K.fx - 1) == pytest.approx(0.004)
    assert math.hypot(frame.intrinsics.cx - K.cx, frame.intrinsics.cy - K.cy) == pytest.approx(1.5)
    # The arm's wrist camera is moved by the draw too; the app believes the config's mount.
    arm = _twin(cfg, r, mode="arm")
    arm.new_scene("env1", 0)
    site = mujoco.mj_name2id(arm.world.model, mujoco.mjtObj.mjOBJ_CAMERA, "wrist_camera")
    mujoco.mj_forward(arm.world.model, arm.world.data)
    T_true = camera_pose(arm.world.model, arm.world.data, site)
    plain = _twin(cfg, "none", mode="arm")
    plain.new_scene("env1", 0)
    mujoco.mj_forward(plain.world.model, plain.world.data)
    assert np.linalg.norm(T_true[:3, 3] - camera_pose(plain.world.model, plain.world.data, site)[:3, 3]) == \
        pytest.approx(0.002, abs=1e-5)


def test_the_finger_runs_off_the_commanded_path_by_the_draw(cfg):
    from hardware.sim.fingertip import FingertipPusher

    path = [np.array([[-0.15, 0.15, 0.01], [0.05, 0.15, 0.01]])]  # along +x, clear of the scene's objects
    out = {}
    for name, r in (("plain", "none"), ("off", neutral().with_values(push_offset=0.003, push_speed_scale=1.25))):
        twin = _twin(cfg, r)
        twin.new_scene("env2", 1)
        res = FingertipPusher(twin, push_speed=0.1, settle_time=0.0).execute(path)
        out[name] = (np.array(res.tracked), res.sim_time, twin.draw)
    (p0, t0, _), (p1, t1, draw) = out["plain"], out["off"]
    assert np.median(p0[:, 1]) == pytest.approx(0.15, abs=5e-4)
    assert np.median(p1[:, 1]) - 0.15 == pytest.approx(draw.push_offset, abs=5e-4)  # + is to the left of +x
    assert abs(draw.push_offset) == pytest.approx(0.003)
    assert len(p1) == pytest.approx(len(p0) / 1.25, abs=2)  # the same path, 1.25 times as fast


def test_the_target_rule_survives_the_eval_lighting_and_hues(cfg):
    from tso_app.cell.session import build_session

    for light, hue in ((0.7, -4.0), (1.3, 4.0), (0.7, 4.0)):
        r = neutral().with_values(light_scale=light, target_hue_offset=hue, color_gain=1.07)
        session = build_session(cfg, fake=True, mode="fingertip", env="env1", randomize=r)
        session.connect()
        session.begin_episode("env1", 1, 0, 1)
        observed = session.perception.observe()
        assert observed.obs.target_pixels >= cfg.features.min_target_pixels
        session.close()


# -- commands ------------------------------------------------------------------------------------------
def test_eval_records_every_draw_and_an_episode_reruns_from_its_seed(tmp_path, capsys):
    out = tmp_path / "e"
    assert main(["eval", "--randomize", "eval", "--episodes", "2", "--seed", "3", "--workers", "1",
                 "--baseline", "heuristic", "--out", str(out), "--json"]) == 0
    lines = [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()]
    assert [x["randomization"]["seed"] for x in lines] == [3, 4]
    assert all(x["randomization"]["profile"] == "eval" and x["randomization"]["objects"] for x in lines)
    assert json.loads((out / "row.json").read_text())["randomize"] == "eval"
    again = tmp_path / "again"
    assert main(["eval", "--randomize", "eval", "--episodes", "1", "--seed", "4", "--workers", "1",
                 "--baseline", "heuristic", "--out", str(again)]) == 0
    rerun = json.loads((again / "episodes.jsonl").read_text())
    assert {k: rerun[k] for k in ("actions", "outcome", "randomization")} == \
        {k: lines[1][k] for k in ("actions", "outcome", "randomization")}


def test_run_fake_records_the_draws_and_randomize_needs_the_local_twin(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["run", "--fake", "--mode", "fingertip", "--randomize", "train", "--baseline", "heuristic",
                 "--seed", "2", "--out", str(out), "--set", "episode.max_steps=2"]) == 0
    entry = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    assert entry["randomization"]["profile"] == "train" and entry["randomization"]["seed"] == 2
    assert json.loads((out / "episode_000" / "episode.json").read_text())["randomization"] == entry["randomization"]
    assert json.loads((out / "run.json").read_text())["randomize"] == "train"
    capsys.readouterr()
    assert main(["run", "--robot", "ur5e", "--randomize", "eval", "--dry-run"]) == 2
    assert capsys.readouterr().err == "--randomize: randomises the twin; add --fake\n"
    assert main(["run", "--fake", "--rtde", "--randomize", "eval", "--out", str(tmp_path / "x")]) == 2
    assert "--randomize: randomises the local twin" in capsys.readouterr().err


def test_train_randomize_reaches_the_training_env_and_the_bundle_manifest(cfg, tmp_path):
    from policies.training import ae, high_level, pipeline, push_obstacle, push_target
    from policies.training.push_target import DDPGSettings
    from policies.twin_sensing import TwinCameraSensor

    # The command: its data stage observes the randomised twin through the camera.
    assert main(["train", "data", "--randomize", "train", "--episodes", "1", "--out", str(tmp_path / "c")]) == 0
    assert json.loads((tmp_path / "c" / "data" / "randomize.json").read_text())["name"] == "train"
    twin = cell.make_twin(cfg, "fingertip", "env1", "train")
    ctx = pipeline.Context(spec=cell.feature_spec(cfg), twin=twin,
                           episode=dataclasses.replace(cell.episode_settings(cfg, "env1", "train"), max_steps=2),
                           work=tmp_path / "w", seed=0, log_every=1)
    assert isinstance(ctx.make_env().sensor, TwinCameraSensor)
    pipeline.stage_data(ctx, 2)
    ae.stage(ctx, epochs=1)
    push_target.stage(ctx, 1, settings=DDPGSettings(updates_per_step=1))
    push_obstacle.stage(ctx, epochs=1)
    high_level.stage(ctx, 1)
    bundle = pipeline.export(ctx, tmp_path / "bundle")
    trained = json.loads((bundle / "manifest.json").read_text())["training"]["randomize"]
    assert set(trained) == {"data", "push_target", "high_level"}
    assert all(v == cell.randomization(cfg, "train").to_dict() for v in trained.values())


@pytest.mark.slow
def test_table_runs_the_real_proxy_rows_alone_and_reports_their_gap(capsys):
    rows = "TSO/real-proxy,TSO/proxy-finger"
    assert main(["table", "--rows", rows, "--episodes", "1", "--seed", "5", "--workers", "1", "--json"]) == 0
    cap = capsys.readouterr()
    result = json.loads(cap.out.strip().splitlines()[-1])
    arm, finger = result["rows"]
    assert (arm["mode"], arm["randomize"], arm["scenes"]) == ("arm", "eval", "env1")
    assert (finger["mode"], finger["randomize"]) == ("fingertip", "eval")
    assert arm["paper"] == {"success_rate": 0.825, "mean_actions": 3.42, "std_actions": 2.01}
    gap = result["real_proxy_gap"]
    assert gap["success_rate"] == arm["success_rate"] - finger["success_rate"]
    assert "real-proxy, arm against fingertip mode on the same 1 seeds" in cap.err


def test_sweep_writes_every_point_with_wilson_intervals_and_a_plot(tmp_path, capsys):
    from tso_app.evaluation.sweep import factor

    out = tmp_path / "s"
    assert main(["sweep", "--factors", "push_offset", "--episodes", "1", "--seed", "0", "--out", str(out)]) == 0
    result = json.loads((out / "sweep.json").read_text())
    points = result["factors"]["push_offset"]["points"]
    assert [p["value"] for p in points] == list(factor("push_offset").values)
    for p in points:
        lo, hi = p["success_rate_95"]
        assert p["episodes"] == 1 and 0.0 <= lo <= p["success_rate"] <= hi <= 1.0
    assert result["factors"]["push_offset"]["eval_range"] == pytest.approx([0.0, 2.0])
    assert result["plain_twin"]["episodes"] == 1
    names = sorted(p.name for p in (out / "episodes").iterdir())
    assert names == sorted(["plain.jsonl"] + [f"push_offset={v}.jsonl" for v in factor("push_offset").values])
    assert len((out / "episodes" / "plain.jsonl").read_text().splitlines()) == 1
    assert (out / "sweep.png").stat().st_size > 1000
    assert main(["sweep", "--factors", "nope", "--out", str(tmp_path / "t")]) == 2


def test_sweep_in_arm_mode_runs_every_point_on_the_arm_twin(tmp_path, monkeypatch):
    """--mode arm runs every evaluation (the plain reference too) on the UR5e twin: each
    episode's session is in arm mode and its twin arm executes the push; the record says so.
    Kept small: push_speed's grid cut to one point, 1 episode of 1 step per evaluation."""
    import tso_app.evaluation.evaluate
    from hardware.sim.robot import TwinRobot
    from tso_app.evaluation import sweep

    monkeypatch.setattr(sweep, "FACTORS", tuple(f._replace(values=(1.2,)) if f.name == "push_speed" else f
                                                for f in sweep.FACTORS))
    real, ran = tso_app.evaluation.evaluate.run_episode, []

    def watched(session, agent, job, k):
        before = session.robot.executions
        entry = real(session, agent, job, k)
        ran.append((job.mode, session.mode, isinstance(session.robot, TwinRobot), session.robot.executions - before))
        return entry

    monkeypatch.setattr(tso_app.evaluation.evaluate, "run_episode", watched)
    out = tmp_path / "s"
    assert main(["sweep", "--mode", "arm", "--factors", "push_speed", "--episodes", "1", "--out", str(out),
                 "--set", "episode.max_steps=1"]) == 0
    assert ran == [("arm", "arm", True, 1)] * 2  # the plain twin, then push_speed = 1.2
    result = json.loads((out / "sweep.json").read_text())
    assert result["mode"] == "arm" and result["plain_twin"]["episodes"] == 1
    assert [(p["value"], p["episodes"]) for p in result["factors"]["push_speed"]["points"]] == [(1.2, 1)]
    assert main(["sweep", "--mode", "wrist", "--out", str(tmp_path / "t")]) == 2


def test_contact_draws_rule_the_table_and_finger_contacts(cfg):
    twin = _twin(cfg, neutral().with_values(friction=0.9, finger_friction=0.7, finger_timeconst=0.02))
    twin.new_scene("env1", 0)
    m, w = twin.world.model, twin.world
    assert m.geom_friction[w.table_geom, 0] == pytest.approx(0.9) and m.geom_priority[w.table_geom] == 1
    assert m.geom_friction[w.fingertip_geom, 0] == pytest.approx(0.7)
    assert m.geom_solref[w.fingertip_geom, 0] == pytest.approx(0.02) and m.geom_priority[w.fingertip_geom] == 2
    assert isinstance(twin.draw.contact, ContactDraw)
    assert all(o.friction == pytest.approx(0.9) for o in twin.scene.objects)
    assert isinstance(cell.randomization(cfg, "train"), RandomizationRanges) and cell.randomization(cfg) is None


def test_depth_median_of_still_frames_removes_noise_and_flying_pixels_and_keeps_exact_frames():
    from hardware.depth_median import median_frame
    from hardware.types import Intrinsics, RGBDFrame

    K = Intrinsics(64, 48, 60.0, 60.0, 31.5, 23.5)
    color = np.zeros((48, 64, 3), np.uint8)
    truth = np.full((48, 64), 0.66, np.float32)
    truth[10:20, 10:20] = 0.63  # a 3 cm box
    exact = RGBDFrame(color, truth.copy(), K, 1.0)
    same = median_frame([exact] * 5)
    assert np.array_equal(same.depth, truth)  # a noise-free twin: the frame itself
    rng = np.random.default_rng(0)
    frames = []
    for k in range(5):
        d = truth + rng.normal(0, 0.002, truth.shape).astype(np.float32)
        d[0, 0] = 0.0 if k < 3 else 0.66  # a hole in 3 of 5 frames: no reading
        d[30, 30] = 0.40 if k == 2 else d[30, 30]  # a flying pixel in one frame
        frames.append(RGBDFrame(color, d.astype(np.float32), K, float(k)))
    m = median_frame(frames)
    assert m.depth[0, 0] == 0.0 and abs(m.depth[30, 30] - 0.66) < 0.006
    one = np.std(frames[0].depth[25:, 25:] - truth[25:, 25:])
    five = np.std(m.depth[25:, 25:] - truth[25:, 25:])
    assert five < 0.7 * one  # ~sqrt(2*5/pi) = 1.8 times less noise
    assert m.timestamp == 4.0 and m.color is frames[-1].color


def test_depth_frames_leave_the_plain_arm_twin_observation_bit_identical(cfg):
    from tso_app.cell.session import build_session

    obs = []
    for n in (1, 5):
        c = cfg.model_copy(update={"camera": cfg.camera.model_copy(update={"depth_frames": n})})
        s = build_session(c, fake=True, mode="arm", env="env1")
        try:
            s.connect()
            s.begin_episode("env1", 3, 0, 1)
            obs.append(s.perception.observe().obs)
        finally:
            s.close()
    assert np.array_equal(obs[0].H, obs[1].H) and np.array_equal(obs[0].M, obs[1].M)


def test_a_camera_too_noisy_for_the_features_is_named_once_an_episode(tmp_path, capsys):
    """At 3x the D415 model (fingertip mode's overhead camera) noise specks read as obstacles all
    over the table and push-target finds no start: the run says so, once an episode, and logs
    it with every look; at the model's own noise it says nothing."""
    from policies.table_level import SPECK_WARN

    noisy = tmp_path / "noisy"
    assert main(["run", "--fake", "--mode", "fingertip", "--randomize", "eval", "--seed", "30000", "--episodes", "2",
                 "--out", str(noisy), "--set", "episode.max_steps=2",
                 "--set", "randomize_eval.depth_noise_scale=[3.0,3.0]"]) == 0
    out = capsys.readouterr().out
    warnings = [ln for ln in out.splitlines() if "warning: the depth image is too noisy" in ln]
    assert [ln.split()[1] for ln in warnings] == ["1", "2"]  # one line in each episode
    steps = [json.loads(ln) for ln in (noisy / "steps.jsonl").read_text().splitlines()]
    assert len(steps) == 4 and all("too noisy" in s["visual"]["depth_noise"] for s in steps)
    assert all(s["visual"]["table_level"]["speck_fraction"] > SPECK_WARN for s in steps)
    quiet = tmp_path / "quiet"
    assert main(["run", "--fake", "--mode", "fingertip", "--randomize", "eval", "--seed", "30000",
                 "--out", str(quiet), "--set", "episode.max_steps=2",
                 "--set", "randomize_eval.depth_noise_scale=[1.0,1.0]"]) == 0
    assert "too noisy" not in capsys.readouterr().out
    steps = [json.loads(ln) for ln in (quiet / "steps.jsonl").read_text().splitlines()]
    assert steps and all("depth_noise" not in s["visual"] and s["visual"]["table_level"]["speck_fraction"] < 0.01
                         for s in steps)


def test_leave_one_out_puts_one_group_back_at_the_plain_twin_and_draws_the_rest(cfg, tmp_path, monkeypatch, capsys):
    """--leave-one-out: each run is [randomize_eval] with one group of factors at the plain twin's
    values and every other factor as the Real-proxy row draws it; plain and all are the two
    references; every run has the same seeds and mode; the picture has a bar a run."""
    import tso_app.evaluation.evaluate
    from hardware.sim.randomize import neutral
    from tso_app.cell import randomization
    from tso_app.evaluation.sweep import GROUPS, LEAVE_OUT_RUNS

    full, plain = randomization(cfg, "eval"), neutral()
    groups_seen: dict = {}
    jobs = []

    def fake_evaluate(job, episodes, workers):
        groups_seen[len(groups_seen)] = job.randomize
        jobs.append((job.seed, job.mode))
        wins = 1 + len(groups_seen) % 2
        entries = [{"episode": k, "outcome": "singulated" if k < wins else "fell", "actions": 3, "seed": job.seed + k}
                   for k in range(episodes)]
        return entries, "policy:fake (test)", 0.0

    monkeypatch.setattr(tso_app.evaluation.evaluate, "evaluate", fake_evaluate)
    out = tmp_path / "loo"
    assert main(["sweep", "--leave-one-out", "--mode", "arm", "--episodes", "2", "--seed", "7", "--out", str(out)]) == 0
    result = json.loads((out / "sweep.json").read_text())
    assert list(result["runs"]) == list(LEAVE_OUT_RUNS) and result["kind"] == "leave_one_out"
    assert groups_seen[0] == "none" and groups_seen[1] == "eval" and jobs == [(7, "arm")] * 6
    for i, group in enumerate(GROUPS, start=2):
        r = groups_seen[i]
        for field in GROUPS[group]:
            assert getattr(r, field) == getattr(plain, field), (group, field)
        others = [f for g, fs in GROUPS.items() if g != group for f in fs if f != "finger_friction"]
        assert all(getattr(r, f) == getattr(full, f) for f in others), group
        assert r.name == f"eval without {group}"
    assert [r["successes"] for r in result["runs"].values()] == [2, 1, 2, 1, 2, 1]
    assert result["runs"]["shapes"]["what"] == "all but shapes: boxes, plain sizes"
    # every run's episodes, for paired comparisons
    lines = [json.loads(ln) for ln in (out / "episodes" / "shapes.jsonl").read_text().splitlines()]
    assert [(e["scene_seed"], e["outcome"]) for e in lines] == [(7, "singulated"), (8, "fell")]
    assert sorted(p.stem for p in (out / "episodes").iterdir()) == sorted(LEAVE_OUT_RUNS)
    assert (out / "sweep.png").stat().st_size > 1000
    # every factor of the profile belongs to exactly one group
    assert sorted(f for fs in GROUPS.values() for f in fs) == sorted(
        f for f in plain.to_dict() if f != "name")
    # runs by name; bad names or mixing with --factors: one line, exit 2
    assert main(["sweep", "--leave-one-out", "--runs", "shapes", "--episodes", "1", "--out", str(tmp_path / "b")]) == 0
    assert list(json.loads((tmp_path / "b" / "sweep.json").read_text())["runs"]) == ["shapes"]
    capsys.readouterr()
    for bad, message in ((["--runs", "nope"], "--runs: 'nope'"), (["--runs", "all,all"], "--runs: twice"),
                         (["--factors", "mass"], "with --leave-one-out give --runs")):
        assert main(["sweep", "--leave-one-out", *bad, "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1
    assert main(["sweep", "--runs", "all", "--out", str(tmp_path / "y")]) == 2
    assert "--runs goes with --leave-one-out" in capsys.readouterr().err
