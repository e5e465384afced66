"""Training stages on tiny data (each asserts its loss falls), the tiny end-to-end pipeline on
the twin (with a resume), and policy bundles (bit-exact round trip, refusals)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from policies import networks as N
from policies.bundle import BundleError, load_agent, load_bundle, save_bundle
from policies.full_state import FULL_STATE_DIM, push_obstacle_label, scene_boxes, full_state_from_twin

torch.set_num_threads(1)


def _drops(losses, k=5):
    return float(np.mean(losses[-k:])) < float(np.mean(losses[:k]))


# -- networks ---------------------------------------------------------------------------------
def test_network_shapes_are_the_papers():
    ae = N.Autoencoder()
    convs = [m for m in ae.encoder.conv if isinstance(m, torch.nn.Conv2d)]
    assert [(c.in_channels, c.out_channels, c.kernel_size, c.stride, c.padding) for c in convs] == [
        (1, 16, (4, 4), (2, 2), (1, 1)), (16, 32, (4, 4), (2, 2), (1, 1)),
        (32, 64, (4, 4), (2, 2), (1, 1)), (64, 128, (4, 4), (2, 2), (1, 1))]
    assert (ae.encoder.fc.in_features, ae.encoder.fc.out_features) == (8192, 256)
    V = torch.rand(2, 1, 128, 128)
    z = ae.encoder(V)
    assert z.shape == (2, 256) and (z >= 0).all()
    out = ae(V)
    assert out.shape == V.shape and (out > 0).all() and (out < 1).all()
    actor = N.Actor()
    assert [m.out_features for m in actor.net if isinstance(m, torch.nn.Linear)] == [400, 300, 2]
    assert actor.net[0].in_features == 260
    assert (actor(torch.randn(4, 260)).abs() <= 1).all()
    assert N.Critic(FULL_STATE_DIM)(torch.randn(3, FULL_STATE_DIM), torch.randn(3, 2)).shape == (3,)
    reg = N.ObstacleRegressor()
    assert [m.out_features for m in reg.net if isinstance(m, torch.nn.Linear)] == [400, 300, 1]
    assert N.QNet(256, 2)(torch.randn(5, 256), torch.randn(5, 2)).shape == (5,)


# -- each stage's learning step on tiny synthetic data ----------------------------------------
def test_autoencoder_loss_falls():
    from policies.training.ae import train_autoencoder

    rng = np.random.default_rng(0)
    V = np.zeros((48, 32, 32), np.float32)
    for v in V:  # a target blob in the centre and one obstacle blob
        v[14:18, 14:18] = 0.5
        r, c = rng.integers(2, 26, 2)
        v[r:r + 5, c:c + 5] = 1.0
    torch.manual_seed(0)
    ae = N.Autoencoder(image_px=32)
    losses = []
    train_autoencoder(ae, V, V[:8], 6, lr=2e-3, batch=8, on_epoch=lambda e, m, o, tl, vl: losses.append(tl),
                      log=lambda *_: None)
    assert losses[-1] < losses[0]


def test_ddpg_critic_and_actor_learn():
    from policies.training.push_target import DDPG, DDPGSettings, Replay

    rng = np.random.default_rng(0)
    cfg = DDPGSettings(hidden=(64, 64), tau=0.05)
    agent = DDPG(4, 3, cfg, seed=0)
    rep = Replay(4, 3, capacity=1000)
    for _ in range(500):  # a bandit: the best action is a = (s0, -s1)
        s = rng.uniform(-1, 1, 3).astype(np.float32)
        a = rng.uniform(-1, 1, 2).astype(np.float32)
        r = -((a[0] - s[0]) ** 2 + (a[1] + s[1]) ** 2)
        rep.add(np.r_[s, 0.0], s, a, r, None, None, True)
    out = [agent.update(rep.sample(rng, 32)) for _ in range(300)]
    assert _drops([o[0] for o in out], 20)  # critic loss
    assert _drops([o[1] for o in out], 20)  # actor loss (-Q) falls as the actor improves


def test_ddpg_critic_only_update_leaves_the_actor_and_its_target():
    from policies.training.push_target import DDPG, DDPGSettings, Replay

    rng = np.random.default_rng(1)
    agent = DDPG(4, 3, DDPGSettings(hidden=(16, 16), tau=0.5), seed=0)
    rep = Replay(4, 3, capacity=100)
    for _ in range(50):
        rep.add(rng.normal(size=4), rng.normal(size=3), rng.uniform(-1, 1, 2), 1.0, None, None, True)
    before = {k: {n: v.clone() for n, v in getattr(agent, k).state_dict().items()}
              for k in ("actor", "actor_t", "critic", "critic_t")}

    def same(k):
        return all(torch.equal(v, before[k][n]) for n, v in getattr(agent, k).state_dict().items())

    for _ in range(3):
        agent.update(rep.sample(rng, 8), train_actor=False)
    assert same("actor") and same("actor_t") and not same("critic") and not same("critic_t")
    agent.update(rep.sample(rng, 8))
    assert not same("actor") and not same("actor_t")


def test_ddpg_pull_to_the_starting_actor_keeps_the_fine_tuned_actor_near_it():
    """bc_weight: the same updates, from the same start, move the actor less the harder it is
    pulled to where it started; without a reference actor the weight does nothing."""
    import copy

    from policies.training.push_target import DDPG, DDPGSettings, Replay

    rng = np.random.default_rng(2)
    rep = Replay(4, 3, capacity=200)
    for _ in range(100):
        s = rng.uniform(-1, 1, 3)
        rep.add(np.r_[s, 0.0], s, rng.uniform(-1, 1, 2), -abs(s[0]), None, None, True)
    x = torch.from_numpy(rep.x[:100])

    def drift(weight, reference=True):
        agent = DDPG(4, 3, DDPGSettings(hidden=(32, 32), bc_weight=weight, lr_actor=1e-2), seed=0)
        start = copy.deepcopy(agent.actor)
        if reference:
            agent.reference = copy.deepcopy(agent.actor).requires_grad_(False)
        r = np.random.default_rng(0)
        for _ in range(60):
            agent.update(rep.sample(r, 16))
        with torch.no_grad():
            return float((agent.actor(x) - start(x)).abs().mean())

    free, pulled = drift(0.0), drift(10.0)
    assert pulled < 0.5 * free, (free, pulled)
    assert drift(10.0, reference=False) == free


def test_push_obstacle_regressor_loss_falls():
    from policies.training.push_obstacle import angular_error_deg, train_regressor

    g = torch.Generator().manual_seed(0)
    z = torch.randn(256, 16, generator=g)
    th = torch.atan2(z[:, 1], z[:, 0])
    torch.manual_seed(0)
    reg = N.ObstacleRegressor(16, (64, 64))
    before = angular_error_deg(reg, z, th)
    losses = train_regressor(reg, z, th, 8, batch=8)
    assert losses[-1] < losses[0]
    assert angular_error_deg(reg, z, th) < before


@pytest.mark.parametrize("prims", [("push_target", "push_obstacle"), ("push_target", "push_obstacle", "slide")])
def test_split_dqn_loss_falls(prims):
    from policies.training.high_level import PrimitiveReplay, SplitDQN, SplitDQNSettings, adim

    rng = np.random.default_rng(0)
    dqn = SplitDQN(prims, SplitDQNSettings(hidden=(64, 64)), seed=0)
    bufs = {p: PrimitiveReplay(prims, p, capacity=500) for p in prims}
    for p in prims:
        for _ in range(300):
            z = rng.normal(size=256).astype(np.float32)
            bufs[p].add(z, np.zeros(adim(p), np.float32), float(np.tanh(z[0])), True, None)
    for p in prims:
        losses = [dqn.update(p, bufs[p].sample(rng, 32)) for _ in range(150)]
        assert _drops(losses, 15), p


def test_split_dqn_bootstraps_from_the_best_valid_next_primitive():
    """y = r + gamma * max over the VALID next primitives of Q^-: an invalid one with a huge Q
    is ignored."""
    import torch

    from policies.training.high_level import PrimitiveReplay, SplitDQN, SplitDQNSettings

    prims = ("push_target", "push_obstacle", "slide")
    dqn = SplitDQN(prims, SplitDQNSettings(hidden=(8,), gamma=0.5, lr=0.0, tau=0.0), seed=0)
    with torch.no_grad():
        for p, bias in (("push_target", 1.0), ("push_obstacle", 3.0), ("slide", 100.0)):
            for net in (dqn.q[p], dqn.qt[p]):
                net.net[-1].weight.zero_()
                net.net[-1].bias.fill_(bias)
    buf = PrimitiveReplay(prims, "push_target", capacity=4)
    nxt = {p: {"z": np.zeros(256, np.float32), "a": np.zeros(n, np.float32), "valid": p != "slide"}
           for p, n in (("push_target", 2), ("push_obstacle", 1), ("slide", 0))}
    buf.add(np.zeros(256, np.float32), np.zeros(2, np.float32), 0.2, False, nxt)
    b = buf.sample(np.random.default_rng(0), 1)
    loss = dqn.update("push_target", b)  # Q = 1; y = 0.2 + 0.5 * max(1, 3) = 1.7
    assert loss == pytest.approx((1.0 - 1.7) ** 2, abs=1e-6)


# -- full state and labels from the twin ------------------------------------------------------
@pytest.fixture(scope="module")
def twin_setup():
    from tso_app.cell import feature_spec, make_twin
    from tso_app.config import load_config

    cfg = load_config(None)
    spec = feature_spec(cfg)
    twin = make_twin(cfg, "fingertip")
    twin.new_scene("env1", 3)
    return cfg, spec, twin


def _slot_centre_and_top(fs, i):
    """Slot i of a full state decoded the test's own way: the footprint centre relative to the
    target (the mean of the 4 corners back from polar), the top height, the present flag."""
    from policies.full_state import H_SCALE, PER_OBJECT, R_SCALE

    slot = fs[i * PER_OBJECT:(i + 1) * PER_OBJECT].astype(float)
    r, c, s = slot[:12].reshape(4, 3).T
    return (r * R_SCALE)[:, None] * np.stack([c, s], axis=1), slot[12] * H_SCALE, slot[13]


def test_full_state_target_first_and_padded(twin_setup):
    """Env1 seed 3 has 8 obstacles, all inside the V crop, listed in the scene out of distance
    order: slot 0 is the target, slots 1..8 the obstacles nearest first, slots 9..13 all zeros."""
    from policies.full_state import MAX_OBSTACLES, PER_OBJECT

    _, spec, twin = twin_setup
    fs = full_state_from_twin(twin, spec)
    assert fs.shape == (FULL_STATE_DIM,) and np.isfinite(fs).all()
    target, obstacles, _, _ = scene_boxes(twin)
    dist = [float(np.linalg.norm(o.xy - target.xy)) for o in obstacles]
    assert len(obstacles) == 8 and dist != sorted(dist)  # the order is the state's to make
    by_distance = [obstacles[k] for k in np.argsort(dist)]
    corners, top, flag = _slot_centre_and_top(fs, 0)
    assert flag == 1.0 and top == pytest.approx(target.top(), abs=1e-6)
    np.testing.assert_allclose(corners + target.xy, target.footprint_corners(), atol=1e-6)
    for i, o in enumerate(by_distance, start=1):
        corners, top, flag = _slot_centre_and_top(fs, i)
        assert flag == 1.0 and top == pytest.approx(o.top(), abs=1e-6), i
        np.testing.assert_allclose(corners + target.xy, o.footprint_corners(), atol=1e-6, err_msg=f"slot {i}")
    padding = fs[(len(obstacles) + 1) * PER_OBJECT:(MAX_OBSTACLES + 1) * PER_OBJECT]
    assert padding.size == (MAX_OBSTACLES - 8) * PER_OBJECT and not padding.any()
    assert np.allclose(fs[-4:] * 0.5, [0.25 - target.xy[0], target.xy[0] + 0.25, 0.25 - target.xy[1],
                                       target.xy[1] + 0.25], atol=1e-6)


def test_push_obstacle_label_points_at_the_tall_obstacle():
    from policies.full_state import ObjectBox

    spec = type("S", (), {"finger_margin": 0.005})()
    T = np.eye(4)
    T[2, 3] = 0.005
    target = ObjectBox("t", T, (0.01, 0.01, 0.005))
    To = np.eye(4)
    To[:3, 3] = (0.0, 0.03, 0.02)
    tall = ObjectBox("o", To, (0.01, 0.01, 0.02))
    Tl = np.eye(4)
    Tl[:3, 3] = (0.02, 0.0, 0.003)
    low = ObjectBox("l", Tl, (0.005, 0.005, 0.003))
    th = push_obstacle_label(target, [tall, low], spec, 0.01, 0.07)
    assert th == pytest.approx(math.pi / 2)
    assert push_obstacle_label(target, [low], spec, 0.01, 0.07) is None


# -- the tiny pipeline on the twin, with a resume ------------------------------------------------
def test_tiny_pipeline_end_to_end_with_resume(twin_setup, tmp_path):
    from policies.training import ae, high_level, pipeline, push_obstacle, push_target
    from policies.training.data import collect, load_shards, shard_paths
    from policies.training.push_target import DDPGSettings

    from dataclasses import replace

    from tso_app.cell import episode_settings

    cfg, spec, twin = twin_setup
    ctx = pipeline.Context(spec=spec, twin=twin, episode=replace(episode_settings(cfg), max_steps=2),
                           work=tmp_path / "w", seed=0, log_every=1)
    collect(ctx.make_env(), ctx.dir("data"), 3, seed_base=ctx.scene_seed_base("data"), steps_per_episode=2,
            shard_episodes=2, log=lambda *_: None)
    data = load_shards(shard_paths(ctx.dir("data")))
    assert len(data["Vt"]) == len(data["fs"]) and data["Vt"].shape[1:] == (128, 128)
    assert (data["i_next"] < len(data["Vt"])).all() and len(data["reward"]) >= 3
    ae.stage(ctx, epochs=1)
    small = DDPGSettings(updates_per_step=1)
    push_target.stage(ctx, 1, settings=small)
    (ctx.dir("push_target") / "final.pt").unlink()  # as if interrupted after the checkpoint
    ctx.resume = True
    push_target.stage(ctx, 2, settings=small)
    rows = (ctx.dir("push_target") / "curve.csv").read_text().strip().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["1", "2"]
    assert (ctx.dir("push_target") / "curve.png").exists()
    # The tiny data (seed 0) holds push-obstacle labels, so the second half always runs.
    assert (data["po_valid"] & np.isfinite(data["po_label"])).sum() > 0
    push_obstacle.stage(ctx, epochs=1)
    high_level.stage(ctx, 1, settings=high_level.SplitDQNSettings(fall_guard=0.04))
    bundle = pipeline.export(ctx, tmp_path / "bundle")
    manifest = json.loads((Path(bundle) / "manifest.json").read_text())
    assert manifest["training"]["timestep"] == twin.settings.timestep  # the twin it was trained on
    assert manifest["training"]["scene_timestep"] == twin.settings.generator.timestep == 0.004
    # The high level learned with the guarded push-target: the bundle's agent runs with it.
    assert manifest["training"]["stages"]["high_level"]["fall_guard"] == 0.04
    assert manifest["agent_options"]["fall_guard_margin"] == 0.04
    from policies.bundle import load_agent

    assert load_agent(bundle, spec).fall_guard == 0.04
    res = pipeline.evaluate_bundle(ctx, bundle, 1)
    # Pinned (measured once): the one-epoch agent pushes obstacles on env1 seed 0 until the two
    # steps are up, and the rate is the singulated share of the episodes it lists.
    assert res["per_episode"] == [{"episode": 0, "seed": 0, "outcome": "timeout", "actions": 2}]
    assert res["primitives"] == {"push_obstacle": 2} and res["outcomes"]["timeout"] == 1
    assert res["episodes"] == 1 and res["success_rate"] == 0.0 and res["mean_actions"] is None


# -- bundles ---------------------------------------------------------------------------------------
def _nets(seed=0):
    torch.manual_seed(seed)
    std_t, std_o = N.Standardizer(), N.Standardizer()
    std_t.fit(torch.randn(50, 256))
    std_o.fit(torch.randn(50, 256) * 2 + 1)
    return {"encoder": N.Encoder(), "std_push_target": std_t, "std_push_obstacle": std_o, "actor": N.Actor(),
            "regressor": N.ObstacleRegressor(), "q_push_target": N.QNet(256, 2), "q_push_obstacle": N.QNet(256, 1)}


PRIMITIVES = {"push_target": {"latent": "std_push_target", "policy": "actor", "q": "q_push_target"},
              "push_obstacle": {"latent": "std_push_obstacle", "policy": "regressor", "q": "q_push_obstacle"}}


def _agent_nets():
    from policies.agents.learned import PrimitiveNets

    return {k: PrimitiveNets(**v) for k, v in PRIMITIVES.items()}


@pytest.fixture(scope="module")
def bundle_dir(tmp_path_factory):
    from tests.synthetic import default_spec

    spec = default_spec()
    d = tmp_path_factory.mktemp("bundle") / "b"
    save_bundle(d, _nets(), spec, name="test", primitives=PRIMITIVES, training={"env": "env1"}, dtype="float16")
    return d, spec


@pytest.mark.parametrize("dtype", ["float32", "float16"])
def test_bundle_round_trip_is_bit_exact(tmp_path, dtype):
    from tests.synthetic import default_spec

    spec = default_spec()
    nets = _nets(1)
    a = save_bundle(tmp_path / "a", nets, spec, name="x", primitives=PRIMITIVES, dtype=dtype)
    loaded = load_bundle(a, spec).nets
    for name, m in nets.items():
        for k, v in m.state_dict().items():
            stored = v if dtype == "float32" or name.startswith("std_") else v.to(torch.float16).to(torch.float32)
            assert torch.equal(loaded[name].state_dict()[k], stored), (name, k)
    b = save_bundle(tmp_path / "b", loaded, spec, name="x", primitives=PRIMITIVES, dtype=dtype)
    ma, mb = (json.loads((p / "manifest.json").read_text()) for p in (a, b))
    assert ma["files"] == mb["files"]  # same bytes, same sha256
    again = load_bundle(b, spec).nets
    for name in nets:
        for k, v in loaded[name].state_dict().items():
            assert torch.equal(again[name].state_dict()[k], v)


def test_loaded_agent_decides_with_q_values(bundle_dir, twin_setup):
    from policies.twin_sensing import TwinTopViewSensor

    d, _ = bundle_dir
    _, spec, twin = twin_setup
    shutil.copytree(d, d.parent / "app_spec", dirs_exist_ok=True)
    m = json.loads((d / "manifest.json").read_text())
    m["feature_spec"] = spec.to_dict()
    (d.parent / "app_spec" / "manifest.json").write_text(json.dumps(m))
    agent = load_agent(d.parent / "app_spec", spec)
    obs = TwinTopViewSensor(twin, spec, method="boxes").observe()
    dec = agent.decide(obs)
    assert dec.primitive in ("push_target", "push_obstacle")
    assert "push_target" in dec.scores and set(dec.scores) <= {k for k, v in dec.valid.items() if v}
    assert agent.decide(obs).action == dec.action  # deterministic
    assert agent.name == "test"


def test_bundle_refuses_a_spec_mismatch_naming_the_field(bundle_dir):
    d, spec = bundle_dir
    other = dataclasses.replace(spec, pixel_size=0.0015)
    with pytest.raises(BundleError) as e:
        load_bundle(d, other)
    assert e.value.field == "feature_spec.pixel_size"
    assert e.value.file.endswith("manifest.json")
    assert "\n" not in str(e.value) and "pixel_size" in str(e.value)


def test_bundle_refuses_a_corrupted_or_missing_weight_file(bundle_dir, tmp_path):
    d, spec = bundle_dir
    bad = tmp_path / "bad"
    shutil.copytree(d, bad)
    raw = bytearray((bad / "actor.pt").read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (bad / "actor.pt").write_bytes(bytes(raw))
    with pytest.raises(BundleError) as e:
        load_bundle(bad, spec)
    assert e.value.file.endswith("actor.pt") and "sha256" in str(e.value) and "\n" not in str(e.value)
    # a broken file whose manifest hash was updated to match is refused when loading its tensors
    junk = bytes(raw[: len(raw) // 3])
    (bad / "actor.pt").write_bytes(junk)
    m = json.loads((bad / "manifest.json").read_text())
    for f in m["files"]:
        if f["path"] == "actor.pt":
            f["sha256"] = hashlib.sha256(junk).hexdigest()
    (bad / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError) as e:
        load_bundle(bad, spec)
    assert e.value.file.endswith("actor.pt") and e.value.field == "networks.actor"
    (bad / "actor.pt").unlink()
    with pytest.raises(BundleError) as e:
        load_bundle(bad, spec)
    assert e.value.file.endswith("actor.pt") and "missing" in str(e.value)


def test_bundle_refuses_a_broken_manifest(bundle_dir, tmp_path):
    d, spec = bundle_dir
    bad = tmp_path / "m"
    shutil.copytree(d, bad)
    (bad / "manifest.json").write_text("{ not json")
    with pytest.raises(BundleError) as e:
        load_bundle(bad, spec)
    assert e.value.file.endswith("manifest.json")
    m = json.loads((d / "manifest.json").read_text())
    m["format_version"] = 99
    (bad / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError) as e:
        load_bundle(bad, spec)
    assert e.value.field == "format_version"


def _scene_with_a_valid_push_obstacle(twin, spec):
    """Env1 seed 0: a scene known to have a valid push-obstacle (asserted, never skipped)."""
    from policies.primitives import push_obstacle_valid
    from policies.twin_sensing import TwinTopViewSensor

    twin.new_scene("env1", 0)
    obs = TwinTopViewSensor(twin, spec, method="boxes").observe()
    assert push_obstacle_valid(obs, spec), "env1 seed 0 no longer has a valid push-obstacle"
    return obs


def test_agent_masks_a_push_obstacle_that_changed_nothing(twin_setup):
    from policies.agents.learned import LearnedAgent

    cfg, spec, twin = twin_setup
    obs = _scene_with_a_valid_push_obstacle(twin, spec)
    nets = _nets(2)
    with torch.no_grad():
        nets["q_push_obstacle"].net[-1].bias.fill_(100.0)  # always prefers push-obstacle
    plain = LearnedAgent(spec, nets, _agent_nets())
    assert [plain.decide(obs).primitive for _ in range(2)] == ["push_obstacle"] * 2
    guarded = LearnedAgent(spec, nets, _agent_nets(), mask_unchanged_push_obstacle=True)
    first, second = guarded.decide(obs), guarded.decide(obs)  # the same observation: nothing moved
    assert (first.primitive, second.primitive) == ("push_obstacle", "push_target")
    assert "masked" in second.note and "push_obstacle" not in second.scores
    guarded.reseed(1)
    assert guarded.decide(obs).primitive == "push_obstacle"
    twin.new_scene("env1", 3)


def test_agent_turns_away_from_a_push_target_that_left_the_target_where_it_was(twin_setup):
    from policies.agents.learned import BLOCKED_TURN, LearnedAgent
    from policies.push import Push
    from policies.twin_sensing import TwinTopViewSensor

    cfg, spec, twin = twin_setup
    twin.new_scene("env1", 3)
    obs = TwinTopViewSensor(twin, spec, method="boxes").observe()
    nets = _nets(3)
    with torch.no_grad():
        nets["q_push_target"].net[-1].bias.fill_(100.0)  # always prefers push-target
    plain = LearnedAgent(spec, nets, _agent_nets())
    a, b = plain.decide(obs), plain.decide(obs)
    assert a.primitive == b.primitive == "push_target" and isinstance(a.push, Push) and a.action == b.action
    turning = LearnedAgent(spec, nets, _agent_nets(), turn_after_blocked=True)
    first = turning.decide(obs)
    second = turning.decide(obs)  # the same observation: the target did not follow the push
    assert first.action == a.action and isinstance(second.push, Push)
    apart = abs(math.remainder(second.action[0] - first.action[0], 2 * math.pi))
    assert apart >= BLOCKED_TURN - 1e-9 and "left the target where it was" in second.note
    # A target that followed its push: nothing is avoided. Moved 30 % of the push or more
    # counts as followed (here the observation's target, moved by hand along the push).
    turning.reseed(0)
    turning.decide(obs)
    theta, d = first.action[:2]
    u = np.array([math.cos(theta), math.sin(theta)])
    stuck = turning.decide(dataclasses.replace(obs, target_xy=np.asarray(obs.target_xy) + 0.29 * d * u))
    assert "left the target where it was" in stuck.note
    turning.reseed(0)
    turning.decide(obs)
    followed = turning.decide(dataclasses.replace(obs, target_xy=np.asarray(obs.target_xy) + 0.31 * d * u))
    assert "left the target where it was" not in followed.note and followed.action == first.action
    twin.new_scene("env1", 3)


def test_bundle_refuses_unknown_agent_options(bundle_dir, tmp_path):
    d, spec = bundle_dir
    bad = tmp_path / "o"
    shutil.copytree(d, bad)
    m = json.loads((bad / "manifest.json").read_text())
    m["agent_options"] = {"explore": True}
    (bad / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError) as e:
        load_agent(bad, spec)
    assert e.value.field == "agent_options"


def _short_ctx(env: str, work):
    """(a training Context of 2-step episodes in ``env``'s fingertip twin, the app's spec, the
    shipped tso-env1 bundle's folder)."""
    from dataclasses import replace

    from policies.training import pipeline
    from tests.conftest import REPO_ROOT
    from tso_app.cell import episode_settings, feature_spec, make_twin
    from tso_app.config import load_config

    cfg = load_config(None)
    spec = feature_spec(cfg)
    ctx = pipeline.Context(spec=spec, twin=make_twin(cfg, "fingertip", env),
                           episode=replace(episode_settings(cfg, env), max_steps=2), work=work, seed=0, log_every=1)
    return ctx, spec, REPO_ROOT / "policies" / "exported" / "tso-env1"


def test_a_walls_high_level_on_the_env1_bundle_adds_slide(tmp_path):
    """The paper's walls experiment: only the high level is trained, on the Env-1 bundle's
    primitives, in the walled cell; the exported bundle has slide as a third head."""
    from policies.bundle import load_agent
    from policies.training import high_level, pipeline

    ctx, spec, env1 = _short_ctx("env3", tmp_path / "w")
    high_level.stage(ctx, 2, settings=high_level.SplitDQNSettings(min_samples=1, batch=2), from_bundle=env1)
    bundle = pipeline.export(ctx, tmp_path / "walls3", from_bundle=env1, name="tso-walls-3")
    agent = load_agent(bundle, spec)
    assert list(agent.primitives) == ["push_target", "push_obstacle", "slide"] and agent.high_level
    assert agent.primitives["slide"].policy is None and agent.primitives["slide"].q == "q_slide"
    import json

    m = json.loads((bundle / "manifest.json").read_text())
    assert m["training"]["stages"]["primitives_from"]["name"] == "tso-env1"
    assert m["training"]["stages"]["high_level"]["primitives"] == ["push_target", "push_obstacle", "slide"]


def test_sdqn_trains_and_its_bundle_decides_among_discrete_directions(tmp_path):
    """The discrete baseline on the Env-1 bundle's features: a tiny run, exported, loaded, and
    its decisions are one of its 16 directions (push-target at the longest distance)."""
    import math
    from dataclasses import replace

    from policies.bundle import load_agent
    from policies.training import pipeline, sdqn
    from policies.twin_sensing import TwinTopViewSensor
    from tests.conftest import REPO_ROOT
    from tso_app.cell import episode_settings, feature_spec, make_twin
    from tso_app.config import load_config

    cfg = load_config(None)
    spec = feature_spec(cfg)
    env1 = REPO_ROOT / "policies" / "exported" / "tso-env1"
    twin = make_twin(cfg, "fingertip", "env1")
    ctx = pipeline.Context(spec=spec, twin=twin, episode=replace(episode_settings(cfg), max_steps=2),
                           work=tmp_path / "w", seed=0, log_every=1)
    sdqn.stage(ctx, 2, settings=sdqn.SDQNSettings(min_samples=1, batch=2), from_bundle=env1)
    bundle = sdqn.export(ctx, tmp_path / "sdqn", from_bundle=env1)
    agent = load_agent(bundle, spec)
    twin.new_scene("env1", 5)
    d = agent.decide(TwinTopViewSensor(twin, spec).observe())
    step = 2 * math.pi / sdqn.BINS
    assert d.primitive in ("push_target", "push_obstacle") and set(d.scores) <= {"push_target", "push_obstacle"}
    theta = d.action[0]
    if "turned" not in d.note:
        assert abs(math.remainder(theta + math.pi, step)) < 1e-6
    if d.primitive == "push_target":
        assert d.action[1] == pytest.approx(spec.push_target_distance[1])


def test_agent_falls_back_when_its_choice_has_no_usable_direction(twin_setup):
    """A push-target boxed in on every side (every finger start blocked): without the option
    the step is an invalid push-target; with fallback_when_unusable the next primitive by
    Q-value that has a usable action is taken, and the note says so."""
    import dataclasses

    from policies.agents.learned import LearnedAgent
    from policies.push import Invalid, Push

    cfg, spec, twin = twin_setup
    obs = _scene_with_a_valid_push_obstacle(twin, spec)
    blocked = np.ones_like(obs.finger_blocked, dtype=bool)
    boxed = obs._replace(finger_blocked=blocked) if hasattr(obs, "_replace") else dataclasses.replace(obs, finger_blocked=blocked)
    nets = _nets(2)
    with torch.no_grad():
        nets["q_push_target"].net[-1].bias.fill_(100.0)  # always prefers push-target
    plain = LearnedAgent(spec, nets, _agent_nets())
    d = plain.decide(boxed)
    assert d.primitive == "push_target" and isinstance(d.push, Invalid) and "no valid action" in d.note
    fb = LearnedAgent(spec, nets, _agent_nets(), fallback=True)
    d = fb.decide(boxed)
    assert d.primitive == "push_obstacle" and isinstance(d.push, Push)
    assert "fell back to push-obstacle" in d.note
    # Where push-target has a usable direction, the option changes nothing.
    assert fb.decide(obs).primitive == plain.decide(obs).primitive == "push_target"
    twin.new_scene("env1", 3)


def test_fine_tuning_starts_from_the_bundles_q_networks(tmp_path):
    """--fine-tune: the heads start as the bundle's own Q-networks (so with no update the
    exported high level scores exactly as the bundle's), exploration starts low, and the
    manifest says so; a head the bundle lacks (slide, in a walled cell) starts fresh."""
    from dataclasses import replace

    import torch

    from policies.bundle import load_bundle
    from policies.training import high_level

    # no update can happen (min_samples beyond what two short episodes give): the heads stay the bundle's
    ctx, spec, env1 = _short_ctx("env1", tmp_path / "w")
    final = high_level.stage(ctx, 2, settings=high_level.SplitDQNSettings(min_samples=10_000, hidden=(400, 300)),
                             from_bundle=env1, fine_tune=True)
    ck = torch.load(final, weights_only=False)
    assert ck["metrics"]["fine_tune"] is True and ck["metrics"]["eps_start"] == high_level.FINE_TUNE_EPS_START
    b = load_bundle(env1, spec)
    for p in ("push_target", "push_obstacle"):
        theirs = b.nets[f"q_{p}"].state_dict()
        for k, v in ck[f"q_{p}"].items():
            assert torch.equal(v, theirs[k].float()), (p, k)
    # without fine-tuning the heads are fresh
    ctx2 = replace(ctx, work=tmp_path / "w2")
    final2 = high_level.stage(ctx2, 1, settings=high_level.SplitDQNSettings(min_samples=10_000), from_bundle=env1)
    ck2 = torch.load(final2, weights_only=False)
    fresh = next(iter(ck2["q_push_target"].values()))
    assert not torch.equal(fresh, next(iter(b.nets["q_push_target"].state_dict().values())).float())
    # slide has no head in the Env-1 bundle: in the walled cell it starts fresh, the others from the bundle
    dqn = high_level.SplitDQN(("push_target", "push_obstacle", "slide"), high_level.SplitDQNSettings(), seed=0)
    assert high_level.init_from_bundle(dqn, env1, spec) == ["push_target", "push_obstacle"]
    with pytest.raises(ValueError, match="fine-tuning needs a bundle"):
        high_level.stage(replace(ctx, work=tmp_path / "w3"), 1, fine_tune=True)


def test_push_target_fine_tune_warms_a_critic_on_the_frozen_actor_then_moves_it(tmp_path):
    """push-target --fine-tune: while only the critic learns the actor stays the bundle's, bit for
    bit; after the warm-up it moves; export swaps that one network into a copy of the bundle
    (everything else the bundle's own), records what it trained on, and refuses a folder that
    already holds a bundle."""
    from dataclasses import replace

    from policies.training import pipeline, push_target
    from policies.training.push_target import FINE_TUNE

    ctx, spec, env1 = _short_ctx("env1", tmp_path / "w")
    b = load_bundle(env1, spec)
    theirs = {k: v.float() for k, v in b.nets["actor"].state_dict().items()}
    small = dataclasses.replace(FINE_TUNE, updates_per_step=2, batch=4)
    final = push_target.fine_tune_stage(ctx, 2, env1, critic_warmup=2, settings=small, min_replay=1)
    ck = torch.load(final, weights_only=False)
    assert all(torch.equal(ck["actor"][k], theirs[k]) for k in theirs)
    assert ck["metrics"]["critic_warmup"] == 2 and ck["metrics"]["from_bundle"] == str(env1)
    rows = (ctx.dir("push_target_ft") / "curve.csv").read_text().strip().splitlines()
    assert len(rows) == 3 and all(r.split(",")[5] not in ("", "nan") for r in rows[1:])  # the critic learned
    # one more episode with the actor learning
    ctx2 = replace(ctx, work=tmp_path / "w2")
    final2 = push_target.fine_tune_stage(ctx2, 3, env1, critic_warmup=2, settings=small, min_replay=1)
    moved = torch.load(final2, weights_only=False)["actor"]
    assert any(not torch.equal(moved[k], theirs[k]) for k in theirs)
    out = pipeline.export_fine_tuned(ctx2, tmp_path / "ft", env1)
    nb = load_bundle(out, spec)
    assert nb.manifest["primitives"] == b.manifest["primitives"]
    assert nb.manifest["agent_options"] == b.manifest["agent_options"] and nb.manifest["metrics"] == {}
    assert nb.manifest["training"]["stages"]["push_target_fine_tune"]["episodes"] == 3
    assert nb.manifest["training"]["randomize"]["push_target_fine_tune"] == "none"
    assert nb.manifest["training"]["fine_tuned_from"]["name"] == b.manifest["name"]
    for k, v in nb.nets["actor"].state_dict().items():
        assert torch.equal(v, moved[k].half().float()), k  # stored in float16, like the bundle
    for net in ("encoder", "std_push_target", "regressor", "q_push_target", "q_push_obstacle"):
        for k, v in nb.nets[net].state_dict().items():
            assert torch.equal(v, b.nets[net].state_dict()[k]), (net, k)
    with pytest.raises(FileExistsError, match="already holds a bundle"):
        pipeline.export_fine_tuned(ctx2, out, env1)
    with pytest.raises(BundleError, match="fine-tuned"):
        pipeline.export_fine_tuned(ctx2, tmp_path / "other", tmp_path / "ft")
    with pytest.raises(ValueError, match="critic_warmup"):
        push_target.fine_tune_stage(replace(ctx, work=tmp_path / "w3"), 2, env1, critic_warmup=3)
    # resumable from its checkpoint, and only for the bundle it started from
    (ctx2.dir("push_target_ft") / "final.pt").unlink()
    with pytest.raises(BundleError, match="fine-tunes"):
        push_target.fine_tune_stage(replace(ctx2, resume=True), 4, out, critic_warmup=2, settings=small)
    # a bundle without a DDPG push-target actor is refused, naming the network
    sdqn = Path(env1).parent / "sdqn-env1"
    with pytest.raises(BundleError, match="not a DDPG actor") as e:
        push_target.fine_tune_stage(replace(ctx, work=tmp_path / "w4"), 2, sdqn, critic_warmup=1)
    assert e.value.field.startswith("networks.")
    push_target.fine_tune_stage(replace(ctx2, resume=True), 4, env1, critic_warmup=2, settings=small, min_replay=1)
    rows = (ctx2.dir("push_target_ft") / "curve.csv").read_text().strip().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["1", "2", "3", "4"]


@pytest.mark.parametrize("argv, field", [
    (["train", "push-target", "--from-bundle", "policies/exported/tso-env1"], "--from-bundle"),
    (["train", "push-target", "--critic-warmup", "5"], "--critic-warmup"),
    (["train", "push-obstacle", "--fine-tune", "--from-bundle", "policies/exported/tso-env1"], "--fine-tune"),
    (["train", "push-target", "--fine-tune", "--from-bundle", "policies/exported/tso-env1", "--episodes", "2",
      "--critic-warmup", "3"], "--critic-warmup"),
    (["train", "push-target", "--fine-tune", "--from-bundle", "policies/exported/tso-env1", "--critic-warmup", "1001"],
     "--critic-warmup"),  # beyond the default 1000 episodes
    (["train", "push-target", "--fine-tune", "--from-bundle", "policies/exported/sdqn-env1"], "networks."),
])
def test_train_push_target_fine_tune_arguments_are_checked(argv, field, tmp_path, capsys):
    from tests.conftest import REPO_ROOT
    from tso_app.cli import main

    argv = [str(REPO_ROOT / a) if a.startswith("policies/") else a for a in argv]
    assert main(argv + ["--out", str(tmp_path / "w")]) == 2
    err = capsys.readouterr().err
    assert field in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "w" / "push_target_ft").exists()


def test_the_fine_tuned_bundle_records_its_ranges_and_loads():
    """tso-env1-robust: the high level fine-tuned on --randomize train from tso-env1; its manifest
    holds the ranges it trained on (those of [randomize_train]) and its measured rows."""
    import json

    from policies.bundle import load_agent
    from tests.conftest import REPO_ROOT
    from tso_app.cell import feature_spec, randomization
    from tso_app.config import load_config

    cfg = load_config(None)
    folder = REPO_ROOT / "policies" / "exported" / "tso-env1-robust"
    m = json.loads((folder / "manifest.json").read_text())
    hl = m["training"]["stages"]["high_level"]
    assert hl["fine_tune"] is True and hl["from_bundle"].endswith("tso-env1")
    assert m["training"]["randomize"]["high_level"] == randomization(cfg, "train").to_dict()
    assert set(m["metrics"]["eval"]) == {"env1_seeds_100000-100999", "proxy_finger_seeds_200000-200199",
                                         "real_proxy_seeds_200000-200199"}
    agent = load_agent(folder, feature_spec(cfg))
    assert list(agent.primitives) == ["push_target", "push_obstacle"] and agent.high_level


def test_the_push_target_fine_tuned_bundle_is_tso_env1_but_its_actor():
    """tso-env1-ptft: tso-env1 with its push-target actor fine-tuned on --randomize train at
    household sizes; every other weight file is tso-env1's, byte for byte, the manifest says
    which bundle it started from (its file hashes), what it trained on and how, and holds its
    measured rows; the agent loads with tso-env1's options."""
    import json

    from tests.conftest import REPO_ROOT
    from tso_app.cell import feature_spec, randomization
    from tso_app.config import load_config

    cfg = load_config(None)
    exported = REPO_ROOT / "policies" / "exported"
    m = json.loads((exported / "tso-env1-ptft" / "manifest.json").read_text())
    src = json.loads((exported / "tso-env1" / "manifest.json").read_text())
    ours = {f["path"]: f["sha256"] for f in m["files"]}
    theirs = {f["path"]: f["sha256"] for f in src["files"]}
    assert set(ours) == set(theirs)
    assert [p for p in ours if ours[p] != theirs[p]] == ["actor.pt"]
    assert m["training"]["fine_tuned_from"]["files"] == src["files"]
    ft = m["training"]["stages"]["push_target_fine_tune"]
    assert ft["from_bundle"] == "policies/exported/tso-env1" and ft["bc_weight"] == 1.0 and ft["critic_warmup"] == 300
    trained = dict(randomization(cfg, "train").to_dict(), size_scale=[0.8, 1.6])
    assert ft["randomize"] == trained == m["training"]["randomize"]["push_target_fine_tune"]
    assert m["agent_options"] == src["agent_options"] and m["primitives"] == src["primitives"]
    assert {"env1_seeds_100000-100999", "proxy_finger_seeds_200000-200199"} <= set(m["metrics"]["eval"])
    agent = load_agent(exported / "tso-env1-ptft", feature_spec(cfg))
    assert agent.fall_guard == 0.04 and list(agent.primitives) == ["push_target", "push_obstacle"]
