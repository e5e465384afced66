"""The twin as Gymnasium environments (tso_app.gym): registration after ``import tso_app``,
Gymnasium's own checker, seeded resets, the action mapping, invalid primitives, the outcome
rule's end, and agreement with the training environment episode by episode."""

from __future__ import annotations

import math
import subprocess
import sys
import warnings

import numpy as np
import pytest

import gymnasium  # the test extras install it: a missing one fails, never skips

import tso_app  # noqa: F401  (registers the environments)

IDS = ("tso/Env1-v0", "tso/Env2-v0", "tso/Env3-v0")
# check_env's only complaint, and a deliberate one: the full state is scaled, not bounded.
EXPECTED_WARNINGS = ("Box observation space minimum value is -infinity", "Box observation space maximum value is infinity")


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env_passes(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    others = [str(w.message) for w in caught if not any(e in str(w.message) for e in EXPECTED_WARNINGS)]
    assert others == []
    assert env.unwrapped.core.env == {"tso/Env1-v0": "env1", "tso/Env2-v0": "env2", "tso/Env3-v0": "env3"}[env_id]
    env.close()


def test_spaces_follow_the_registry():
    from policies.full_state import FULL_STATE_DIM
    from policies.primitives import REGISTRY

    env = gymnasium.make("tso/Env1-v0").unwrapped
    names = list(REGISTRY)
    assert env.action_space["primitive"].n == len(names) == 3
    assert env.action_space["params"].shape == (2,)  # push_target's (theta, d), the most
    assert set(env.observation_space) == {f"V_{n}" for n in names} | {"full_state", "valid"}
    assert env.observation_space["V_push_target"].shape == (128, 128)
    assert env.observation_space["full_state"].shape == (FULL_STATE_DIM,)


def test_action_mapping_numbers(cfg):
    from tso_app.cell import feature_spec
    from tso_app.gym.actions import ActionCodec

    spec = feature_spec(cfg)
    codec = ActionCodec(spec)
    dmin, dmax = spec.push_target_distance
    assert codec.decode({"primitive": 0, "params": [0.5, -1.0]}) == ("push_target", (math.pi / 2, dmin))
    assert codec.decode({"primitive": 0, "params": [-1.0, 1.0]}) == ("push_target", (-math.pi, dmax))
    name, (theta,) = codec.decode({"primitive": 1, "params": [-0.5, 0.9]})  # the second entry is ignored
    assert name == "push_obstacle" and theta == pytest.approx(-math.pi / 2)
    assert codec.decode({"primitive": 2, "params": [0.3, 0.3]}) == ("slide", ())
    assert codec.decode({"primitive": 0, "params": [7.0, -7.0]}).params == (math.pi, dmin)  # clipped
    a = codec.encode("push_target", (0.25, 0.05))
    back = codec.decode(a).params
    assert back[0] == pytest.approx(0.25, abs=1e-12) and back[1] == pytest.approx(0.05, abs=1e-12)
    for bad in ({"primitive": 3, "params": [0, 0]}, {"primitive": 0, "params": [np.nan, 0]},
                {"primitive": 0, "params": [0.0]}, {"params": [0, 0]}):
        with pytest.raises(ValueError, match="action"):
            codec.decode(bad)


def test_seeded_reset_is_the_eval_scene_and_deterministic(cfg):
    from policies.training.env import SingulationEnv
    from tso_app.cell import episode_settings, feature_spec, make_twin

    env = gymnasium.make("tso/Env2-v0")
    a, info = env.reset(seed=5)
    assert info["scene_seed"] == 5
    core = SingulationEnv(make_twin(cfg, "fingertip", "env2"), feature_spec(cfg), episode_settings(cfg, "env2"))
    obs, fs = core.reset(5)
    assert np.array_equal(a["V_push_target"], obs.V_push_target) and np.array_equal(a["full_state"], fs)
    follow = [env.reset()[1]["scene_seed"] for _ in range(2)]
    b, _ = env.reset(seed=5)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert [env.reset()[1]["scene_seed"] for _ in range(2)] == follow and len(set(follow + [5])) == 3


def test_an_invalid_primitive_changes_nothing_and_costs_a_quarter():
    env = gymnasium.make("tso/Env1-v0")  # no walls: slide is never valid
    u = env.unwrapped
    obs, _ = env.reset(seed=2)
    assert obs["valid"].tolist()[2] == 0
    w = u.core.twin.world
    before = {n: w.object_pose(n) for n in w.object_names}
    obs2, reward, terminated, truncated, info = env.step({"primitive": 2, "params": np.zeros(2)})
    assert reward == -0.25 and info["invalid"] and "walls" in info["invalid_reason"]
    assert not terminated and not truncated and info["steps"] == 1 and info["outcome"] == ""
    assert all(np.array_equal(before[n], w.object_pose(n)) for n in before)
    assert all(np.array_equal(obs[k], obs2[k]) for k in obs)


def test_the_time_limit_is_the_outcome_rules_timeout():
    env = gymnasium.make("tso/Env1-v0", overrides=["episode.max_steps=2"])
    env.reset(seed=2)
    slide = {"primitive": 2, "params": np.zeros(2)}
    first = env.step(slide)
    second = env.step(slide)
    assert first[2:4] == (False, False)
    assert second[2:4] == (False, True) and second[4]["outcome"] == "timeout"


@pytest.mark.slow
@pytest.mark.parametrize("env_name, env_id", [("env1", "tso/Env1-v0"), ("env3", "tso/Env3-v0")])
def test_an_agent_through_gymnasium_has_the_training_envs_episodes(cfg, env_name, env_id):
    """The random agent on seeds 0..3 (env1: a fall; env3: four successes with the twin's rubber
    fingertip, which took its one collision away) through
    gymnasium.make and through policies.training.evaluate (the loop `tso-app eval` agrees
    with): the same outcomes after the same number of actions."""
    from policies.agents import BASELINES
    from policies.training.env import SingulationEnv
    from policies.training.evaluate import evaluate
    from tso_app.cell import episode_settings, feature_spec, make_twin

    spec = feature_spec(cfg)
    core = SingulationEnv(make_twin(cfg, "fingertip", env_name), spec, episode_settings(cfg, env_name))
    ref = evaluate(core, BASELINES["random"](spec, 0), 4, seed0=0, log=None)["per_episode"]
    if env_name == "env1":
        assert {e["outcome"] for e in ref} != {"singulated"}  # a failure in the mix
    env = gymnasium.make(env_id)
    u, ag, got, rewards = env.unwrapped, BASELINES["random"](spec, 0), [], []
    for s in range(4):
        ag.reseed(s)
        env.reset(seed=s)
        n = 0
        while True:
            d = ag.decide(u.observation)
            _, r, terminated, truncated, info = env.step(u.codec.encode(d.primitive, d.action))
            n += 1
            rewards.append(r)
            if terminated or truncated:
                got.append((info["outcome"], n))
                break
    assert got == [(e["outcome"], e["actions"]) for e in ref]
    assert set(rewards) <= {1.0, -1.0, -0.1, -0.25} and rewards.count(1.0) == sum(o == "singulated" for o, _ in got)


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def test_import_tso_app_stays_light_and_registers_when_gymnasium_comes():
    p = _python("import sys, tso_app; assert 'gymnasium' not in sys.modules, 'imported gymnasium'; "
                "import gymnasium; print(sorted(i for i in gymnasium.registry if i.startswith('tso/')))")
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == str(sorted(IDS))


def test_a_fresh_process_makes_it_by_the_module_qualified_id():
    """What a Ray worker that imported nothing of ours does."""
    p = _python("import gymnasium; e = gymnasium.make('tso_app.gym:tso/Env3-v0'); o, i = e.reset(seed=1); "
                "print(i['scene_seed'], o['valid'].tolist())")
    assert p.returncode == 0, p.stderr
    assert p.stdout.split()[0] == "1"
