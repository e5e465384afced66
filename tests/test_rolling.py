"""The roll guard: a lying cylinder told from its heightmap, and push-targets that would roll it
off the table refused or turned (policies.rolling, policies.agents.learned)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from policies.agents.learned import guard_push_target, predicted_target_centre
from policies.bundle import BundleError, load_agent
from policies.features import observe
from policies.primitives import push_target
from policies.push import Push
from policies.rolling import roll_axis
from tests.conftest import REPO_ROOT, tso_env1_with_options
from tests.synthetic import Box, default_spec, rasterize

SPEC = default_spec()
GRID = SPEC.grid()


def find_roller(obs):
    """roll_axis with the 25 radii of roll docs/sim-to-real.md's runs used."""
    return roll_axis(obs, 25.0)


def _solid(centre, yaw, height_of) -> tuple[np.ndarray, np.ndarray]:
    """(H, M) of one target whose height at body-frame (t along, s across) is height_of(t, s)
    (0 or NaN outside it)."""
    X, Y = GRID.cell_centres()
    dx, dy = X - centre[0], Y - centre[1]
    c, s_ = math.cos(yaw), math.sin(yaw)
    t, s = dx * c + dy * s_, -dx * s_ + dy * c
    with np.errstate(invalid="ignore"):
        h = np.nan_to_num(height_of(t, s), nan=0.0)
    H = np.where(h > 0, h, 0).astype(np.float32)
    return H, H > 0


def cylinder(centre, yaw, r, half_length, capsule=False):
    def h(t, s):
        past = np.maximum(np.abs(t) - half_length, 0) if capsule else np.where(np.abs(t) <= half_length, 0, np.inf)
        q = r * r - s * s - past * past
        return np.where(q >= 0, r + np.sqrt(np.maximum(q, 0)), 0)

    return _solid(centre, yaw, h)


def dome(centre, yaw, a, b, c):  # an ellipsoid lying flat: what rests rather than rolls
    return _solid(centre, yaw, lambda t, s: c * np.sqrt(np.maximum(1 - (t / a) ** 2 - (s / b) ** 2, 0)))


def _obs(H, M, noise=0.0, seed=0):
    if noise:
        H = H + np.random.default_rng(seed).normal(0, noise, H.shape).astype(np.float32) * (H > 0)
    return observe(H, M, GRID, SPEC, walls=False)


@pytest.mark.parametrize("capsule", [False, True])
@pytest.mark.parametrize("yaw", [0.0, 0.6, math.pi / 2])
def test_a_lying_cylinder_or_capsule_is_a_roller_across_its_axis(capsule, yaw):
    r = 0.012
    obs = _obs(*cylinder((0.02, -0.03), yaw, r, 0.03, capsule))
    roller = find_roller(obs)
    assert roller is not None
    axis = np.array([math.cos(yaw), math.sin(yaw)])
    assert abs(float(roller.normal @ axis)) < 0.05  # it rolls across its axis
    assert roller.radius == pytest.approx(r, rel=0.1)
    # and still under a millimetre of depth noise
    assert find_roller(_obs(*cylinder((0.02, -0.03), yaw, r, 0.03, capsule), noise=0.001, seed=3)) is not None


def test_flat_tops_domes_and_short_rollers_are_not_rollers():
    box = Box((0.0, 0.0), (0.03, 0.012, 0.012), yaw=0.3)  # as long and as tall as the cylinder above
    assert find_roller(_obs(*rasterize([box], GRID))) is None
    assert find_roller(_obs(*rasterize([box], GRID), noise=0.001, seed=1)) is None
    standing = _solid((0.0, 0.0), 0.0, lambda t, s: np.where(t * t + s * s <= 0.015 ** 2, 0.03, 0))
    assert find_roller(_obs(*standing)) is None  # a standing can: a flat disc
    assert find_roller(_obs(*dome((0.0, 0.0), 0.2, 0.04, 0.02, 0.014))) is None  # its ridge falls along its length
    assert find_roller(_obs(*cylinder((0.0, 0.0), 0.0, 0.015, 0.008))) is None  # wider than long: no axis to roll about


def test_the_roll_offset_is_across_the_axis_and_grows_as_the_square_of_the_speed_across():
    obs = _obs(*cylinder((0.0, 0.0), math.pi / 2, 0.01, 0.03))  # axis along y: it rolls along x
    roller = find_roller(obs)
    across = roller.offset(np.array([1.0, 0.0]))
    assert abs(across[0]) == pytest.approx(25 * roller.radius, rel=1e-6) and abs(across[1]) < 0.1 * abs(across[0])
    diagonal = roller.offset(np.array([math.cos(math.pi / 4), math.sin(math.pi / 4)]))
    assert np.linalg.norm(diagonal) == pytest.approx(0.5 * np.linalg.norm(across), rel=0.1)
    assert np.linalg.norm(roller.offset(np.array([0.0, 1.0]))) < 0.01 * np.linalg.norm(across)
    assert np.sign(roller.offset(np.array([-1.0, 0.0]))[0]) == -np.sign(across[0])


def test_the_fall_guard_checks_where_a_roller_stops():
    # A cylinder (radius 1 cm, axis along y) 12 cm from the +x edge, pushed 4 cm toward it: its
    # centre ends ~6 cm from the edge, which the plain fall guard (4 cm) lets through; rolled on
    # 25 radii, it is off the table.
    obs = _obs(*cylinder((0.13, 0.0), math.pi / 2, 0.01, 0.03))
    roller = find_roller(obs)
    assert roller is not None
    toward = push_target(obs, 0.0, 0.04, SPEC)
    assert isinstance(toward, Push)
    assert predicted_target_centre(obs, toward, SPEC)[0] < 0.25 - 0.04
    assert guard_push_target(obs, toward, SPEC, 0.04) is toward
    assert guard_push_target(obs, toward, SPEC, 0.04, roller) is None
    # Along its axis it slides and stops with the finger: the same guard lets that push through.
    along = push_target(obs, math.pi / 2, 0.04, SPEC)
    assert isinstance(along, Push) and guard_push_target(obs, along, SPEC, 0.04, roller) is along
    # Away from the near edge, across the table, there is room for the roll.
    away = push_target(obs, math.pi, 0.04, SPEC)
    assert isinstance(away, Push) and guard_push_target(obs, away, SPEC, 0.04, roller) is away


def test_the_agent_with_the_option_turns_a_push_that_would_roll_the_target_off(tmp_path):
    agent = load_agent(tso_env1_with_options(tmp_path, "on", roll_guard_per_radius=25.0), SPEC)
    assert agent.roll_per_radius == 25.0
    obs = _obs(*cylinder((0.13, 0.0), math.pi / 2, 0.01, 0.03))
    d = agent.decide(obs)
    assert d.primitive == "push_target" and isinstance(d.push, Push)
    assert "the target rolls (radius 1.0 cm)" in d.note
    roller = find_roller(obs)
    u = np.array([math.cos(d.action[0]), math.sin(d.action[0])])
    end = predicted_target_centre(obs, d.push, SPEC) + roller.offset(u)
    assert np.all(np.abs(end) <= 0.25 - 0.04 + 1e-9)
    # The same bundle without the option (the shipped tso-env1 asks for it: 25 radii).
    assert load_agent(REPO_ROOT / "policies/exported/tso-env1", SPEC).roll_per_radius == 25.0
    plain = load_agent(tso_env1_with_options(tmp_path, "off", roll_guard_per_radius=None), SPEC)
    assert plain.roll_per_radius == 0.0
    p = plain.decide(obs)  # without the guard it pushes toward the near edge, and the roll ends off the table
    u = np.array([math.cos(p.action[0]), math.sin(p.action[0])])
    assert "rolls" not in p.note and abs(p.action[0] - d.action[0]) > math.radians(20)
    assert (predicted_target_centre(obs, p.push, SPEC) + roller.offset(u))[0] > 0.25
    box = _obs(*rasterize([Box((0.13, 0.0), (0.03, 0.01, 0.01), yaw=math.pi / 2)], GRID))
    agent.reseed(0), plain.reseed(0)
    a, b = agent.decide(box), plain.decide(box)
    assert (a.primitive, a.action, a.note) == (b.primitive, b.action, b.note)  # a box: no roll guard


@pytest.mark.parametrize("value", [-1.0, 101.0, float("nan"), "25", True])
def test_a_bundle_refuses_a_roll_guard_out_of_range(tmp_path, value):
    with pytest.raises(BundleError) as e:
        load_agent(tso_env1_with_options(tmp_path, "b", roll_guard_per_radius=value), SPEC)
    assert e.value.field == "agent_options" and "roll_guard_per_radius" in str(e.value)


def test_the_config_turns_an_agent_option_off_over_the_bundles_own(tmp_path, capsys):
    """[policy] agent_options (--set policy.agent_options={...}) runs the shipped bundle with
    an option changed: the same decision as a bundle whose manifest says so, named in the
    description."""
    from tso_app.cell.agents import make_agent
    from tso_app.cli import main
    from tso_app.config import apply_overrides, load_config, parse_override

    cfg = load_config()
    shipped, shipped_desc = make_agent(cfg, SPEC, None, None)
    assert shipped.roll_per_radius == 25.0 and "roll_guard" not in shipped_desc  # tso-env1's own option
    off = apply_overrides(cfg, *parse_override("policy.agent_options={roll_guard_per_radius=0.0}"))
    agent, desc = make_agent(off, SPEC, None, None)
    assert agent.roll_per_radius == 0.0 and agent.fall_guard == 0.04  # the bundle's own guard kept
    assert desc.endswith("tso-env1, roll_guard_per_radius=0.0)")
    manifest = load_agent(tso_env1_with_options(tmp_path, "off", roll_guard_per_radius=None), SPEC)
    obs = _obs(*cylinder((0.13, 0.0), math.pi / 2, 0.01, 0.03))
    a, b = agent.decide(obs), manifest.decide(obs)
    assert (a.primitive, a.action, a.note) == (b.primitive, b.action, b.note)
    assert "rolls" not in a.note and "rolls" in shipped.decide(obs).note
    # The override wins over any of the manifest's values, and a baseline takes no options.
    no_fall_guard = apply_overrides(cfg, *parse_override("policy.agent_options={fall_guard_margin=0.0}"))
    assert make_agent(no_fall_guard, SPEC, None, None)[0].fall_guard == 0.0
    assert make_agent(off, SPEC, None, "heuristic")[1] == "baseline:heuristic"
    # eval's row names the options it ran with.
    assert main(["eval", "--episodes", "1", "--workers", "1", "--json", "--set",
                 "policy.agent_options={roll_guard_per_radius=25.0}"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["agent_options"] == {"roll_guard_per_radius": 25.0} and out["episodes"] == 1
    # Out of range on the command line: one line naming the key, exit 2, nothing run.
    assert main(["eval", "--episodes", "1", "--set", "policy.agent_options={roll_guard_per_radius=500}"]) == 2
    err = capsys.readouterr().err
    assert "agent_options.roll_guard_per_radius" in err and "<= 100" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("bad", [{"roll_guard_per_radius": 500.0}, {"nope": True}, {"fall_guard_margin": float("inf")},
                                 {"mask_unchanged_push_obstacle": 1}, {"fall_guard_chain": 1},
                                 {"turn_after_blocked_push": "yes"}, ["roll_guard_per_radius"]])
def test_load_agent_checks_overrides_itself(bad):
    with pytest.raises(BundleError) as e:
        load_agent(REPO_ROOT / "policies/exported/tso-env1", SPEC, bad, overrides_from="--here")
    assert e.value.field == "--here"


def test_turn_after_blocked_push_is_an_agent_option_off_unless_asked():
    from tso_app.config import apply_overrides, load_config, parse_override

    assert load_agent(REPO_ROOT / "policies/exported/tso-env1", SPEC).turn_after_blocked is False
    cfg = apply_overrides(load_config(None), *parse_override("policy.agent_options={turn_after_blocked_push=true}"))
    overrides = cfg.policy.agent_options.overrides()
    assert overrides == {"turn_after_blocked_push": True}
    assert load_agent(REPO_ROOT / "policies/exported/tso-env1", SPEC, overrides).turn_after_blocked is True
