"""The contract for policy bundles, the decisions their networks make, the JSON the app writes
and the Gymnasium action (issue 31): a bundle the loader cannot trust is exit 2 at load, one
line naming the file and the field; a decision with numbers that are not finite is refused
before anything moves (run: exit 4; eval: counted as refused); no record holds a bare NaN;
an action outside the Gymnasium space is refused, never truncated."""

from __future__ import annotations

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
from tso_app.cli import main

SHIPPED = Path(__file__).resolve().parents[1] / "policies" / "exported"

# Small networks (the wiring rules hold for any size): latent 16.
L = 16


def _tso_nets(seed: int = 0) -> tuple[dict, dict]:
    torch.manual_seed(seed)
    nets = {"encoder": N.Encoder(latent_dim=L, channels=(2, 2, 2, 2)), "std_push_target": N.Standardizer(L),
            "std_push_obstacle": N.Standardizer(L), "actor": N.Actor(L + 4, (8,)),
            "regressor": N.ObstacleRegressor(L, (8,)), "q_push_target": N.QNet(L, 2, (8,)),
            "q_push_obstacle": N.QNet(L, 1, (8,))}
    prims = {"push_target": {"latent": "std_push_target", "policy": "actor", "q": "q_push_target"},
             "push_obstacle": {"latent": "std_push_obstacle", "policy": "regressor", "q": "q_push_obstacle"}}
    return nets, prims


def _sdqn_nets() -> tuple[dict, dict]:
    torch.manual_seed(1)
    nets = {"encoder": N.Encoder(latent_dim=L, channels=(2, 2, 2, 2)), "std_push_target": N.Standardizer(L),
            "sdqn_push_target": N.DiscreteQNet(L, 8, 2, (8,))}
    return nets, {"push_target": {"latent": "std_push_target", "policy": "sdqn_push_target", "q": "sdqn_push_target"}}


@pytest.fixture(scope="module")
def spec():
    from tests.synthetic import default_spec

    return default_spec()


@pytest.fixture(scope="module")
def bundles(tmp_path_factory, spec):
    root = tmp_path_factory.mktemp("bundles")
    nets, prims = _tso_nets()
    tso = save_bundle(root / "tso", nets, spec, name="t", primitives=prims, dtype="float32")
    nets, prims = _sdqn_nets()
    sdqn = save_bundle(root / "sdqn", nets, spec, name="s", primitives=prims, kind="sdqn", dtype="float16")
    return {"tso": tso, "sdqn": sdqn}


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def _manifest(d: Path) -> dict:
    return json.loads((d / "manifest.json").read_text())


def _write_manifest(d: Path, m: dict) -> None:
    (d / "manifest.json").write_text(json.dumps(m))


def _rewrite_weights(d: Path, net: str, change) -> None:
    """Change one network's stored tensors (``change(state)`` in place) and update its sha256,
    so that only the new check can refuse it."""
    m = _manifest(d)
    fname = m["networks"][net]["file"]
    state = torch.load(d / fname, weights_only=True)
    change(state)
    torch.save(state, d / fname)
    for f in m["files"]:
        if f["path"] == fname:
            f["sha256"] = hashlib.sha256((d / fname).read_bytes()).hexdigest()
    _write_manifest(d, m)


def _refused(d: Path, spec) -> BundleError:
    with pytest.raises(BundleError) as e:
        load_bundle(d, spec)
    assert "\n" not in e.value.line()
    return e.value


# ---- row 1: manifest fields -------------------------------------------------------------------
@pytest.mark.parametrize("field, value, words", [
    ("kind", "bogus", "unknown bundle kind 'bogus'"),
    ("kind", None, "unknown bundle kind None"),
    ("name", 7, "must be a non-empty string"),
    ("weights", {}, "unknown section 'weights'"),
])
def test_a_manifest_field_the_app_does_not_know_is_refused_naming_it(bundles, spec, tmp_path, field, value, words):
    d = _copy(bundles["tso"], tmp_path / "b")
    m = _manifest(d)
    if value is None:
        del m[field]
    else:
        m[field] = value
    _write_manifest(d, m)
    e = _refused(d, spec)
    assert e.file == str(d / "manifest.json") and e.field == field and words in str(e)


@pytest.mark.parametrize("dtype", ["complex128", "float64", "int8", None])
def test_a_weight_dtype_the_app_does_not_load_is_refused_naming_the_network(bundles, spec, tmp_path, dtype):
    d = _copy(bundles["tso"], tmp_path / "b")
    m = _manifest(d)
    m["networks"]["actor"]["dtype"] = dtype
    _write_manifest(d, m)
    e = _refused(d, spec)
    assert e.file == str(d / "manifest.json") and e.field == "networks.actor.dtype"
    assert f"weight dtype {dtype!r} is not one this app loads (float16, float32)" in str(e)


def test_tensors_stored_in_another_dtype_than_the_manifest_says_are_refused(bundles, spec, tmp_path):
    d = _copy(bundles["sdqn"], tmp_path / "b")  # float16 weights
    _rewrite_weights(d, "sdqn_push_target", lambda s: s.update({k: v.to(torch.float64) for k, v in s.items()}))
    e = _refused(d, spec)
    assert e.file == str(d / "sdqn_push_target.pt") and e.field == "networks.sdqn_push_target.dtype"
    assert "stored as float64, the manifest says float16" in str(e)


def test_the_shipped_bundles_still_load(spec):
    for d in sorted(SHIPPED.iterdir()):
        assert load_bundle(d, spec).manifest["kind"] in ("tso", "push_target_only", "sdqn"), d.name


# ---- row 2: every weight file finite, shapes as the manifest says ------------------------------
@pytest.mark.parametrize("kind, net", [("tso", n) for n in _tso_nets()[0]] + [("sdqn", n) for n in _sdqn_nets()[0]])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_weight_that_is_not_finite_is_refused_at_load_naming_the_file(bundles, spec, tmp_path, kind, net, bad):
    d = _copy(bundles[kind], tmp_path / "b")

    def poison(state):
        key = sorted(state)[-1]
        state[key].view(-1)[0] = bad

    _rewrite_weights(d, net, poison)
    e = _refused(d, spec)
    assert e.file == str(d / f"{net}.pt") and e.field == f"networks.{net}"
    assert str(e).startswith("weights not finite: tensor ") and "1 NaN or inf value(s)" in str(e)


def test_a_weight_file_whose_shapes_are_not_the_manifests_is_refused(bundles, spec, tmp_path):
    d = _copy(bundles["tso"], tmp_path / "b")
    _rewrite_weights(d, "q_push_target", lambda s: s.update({"net.0.weight": s["net.0.weight"][:, :-1].clone()}))
    e = _refused(d, spec)
    assert e.file == str(d / "q_push_target.pt") and e.field == "networks.q_push_target"
    assert "size mismatch for net.0.weight" in str(e)


def _resized(d: Path, net: str, cls, **kwargs) -> None:
    """Replace one network by a consistent one of other sizes (kwargs and weights agree)."""
    from policies.bundle import network_config

    m = _manifest(d)
    module = cls(**kwargs)
    fname = m["networks"][net]["file"]
    torch.save({k: v.to(torch.float32) for k, v in module.state_dict().items()}, d / fname)
    m["networks"][net]["kwargs"] = network_config(module)[1]
    for f in m["files"]:
        if f["path"] == fname:
            f["sha256"] = hashlib.sha256((d / fname).read_bytes()).hexdigest()
    _write_manifest(d, m)


@pytest.mark.parametrize("net, cls, kwargs, words", [
    ("std_push_obstacle", N.Standardizer, {"dim": L + 1}, f"dim {L + 1} is not the encoder's latent_dim {L}"),
    ("actor", N.Actor, {"n_in": L, "hidden": (8,)}, f"push_target's policy reads {L} inputs; the encoder's latent makes {L + 4}"),
    ("actor", N.Actor, {"n_in": L + 4, "hidden": (8,), "n_out": 3}, "push_target has 2 parameter(s) but its policy network's action has 3"),
    ("regressor", N.ObstacleRegressor, {"n_in": L + 4, "hidden": (8,)}, f"reads {L + 4} inputs"),
    ("q_push_obstacle", N.QNet, {"latent_dim": L, "action_dim": 2, "hidden": (8,)}, "push_obstacle has 1 parameter(s) but its q network's action has 2"),
    ("encoder", N.Encoder, {"image_px": 64, "latent_dim": L, "channels": (2, 2, 2, 2)}, "image_px 64 is not the visual state's side"),
])
def test_networks_that_do_not_fit_together_are_refused_naming_the_kwargs(bundles, spec, tmp_path, net, cls, kwargs, words):
    d = _copy(bundles["tso"], tmp_path / "b")
    _resized(d, net, cls, **kwargs)
    e = _refused(d, spec)
    assert e.file == str(d / "manifest.json") and e.field == f"networks.{net}.kwargs" and words in str(e)


def test_a_network_in_the_wrong_role_is_refused(bundles, spec, tmp_path):
    d = _copy(bundles["tso"], tmp_path / "b")
    m = _manifest(d)
    m["primitives"]["push_target"]["q"] = "actor"
    _write_manifest(d, m)
    e = _refused(d, spec)
    assert e.field == "primitives.push_target.q" and "must be one of QNet, DiscreteQNet, got Actor" in str(e)


def test_bundle_errors_are_exit_2_one_line(bundles, spec, tmp_path, capsys):
    d = _copy(bundles["tso"], tmp_path / "b")
    _rewrite_weights(d, "actor", lambda s: s["net.0.bias"].fill_(math.nan))
    from tso_app.cell.agents import make_agent
    from tso_app.config import load_config
    from tso_app.errors import BadInput

    with pytest.raises(BadInput) as e:
        make_agent(load_config(None), spec, str(d), None)
    assert str(e.value).startswith(f"{d / 'actor.pt'}: networks.actor: weights not finite: tensor net.0.bias")


# ---- row 3: decisions that are not finite --------------------------------------------------
def _blow(state) -> None:
    """Finite float32 weights whose output is NaN for every input: the first layer gives 1e30
    on every unit, the next overflows to inf, and the last sums +inf and -inf."""
    layers = sorted({k.rsplit(".", 1)[0] for k in state if k.endswith(".weight")}, key=lambda k: int(k.split(".")[-1]))
    for k, v in state.items():
        state[k] = torch.zeros_like(v, dtype=torch.float32)
    state[f"{layers[0]}.bias"].fill_(1e30)
    for mid in layers[1:-1]:
        state[f"{mid}.weight"].fill_(1e30)
    state[f"{layers[-1]}.weight"].fill_(1e30)
    state[f"{layers[-1]}.weight"][:, ::2] = -1e30


def _overflowing(src: Path, dst: Path, nets: list[str]) -> Path:
    """A copy of ``src`` whose ``nets`` have finite weights that give NaN (_blow)."""
    d = _copy(src, dst)
    for net in nets:
        _rewrite_weights(d, net, _blow)
        m = _manifest(d)
        m["networks"][net]["dtype"] = "float32"
        _write_manifest(d, m)
    return d


def _observation(seed: int = 3):
    from policies.twin_sensing import TwinTopViewSensor
    from tso_app.cell import feature_spec, make_twin
    from tso_app.config import load_config

    cfg = load_config(None)
    twin = make_twin(cfg, "fingertip", "env1")
    twin.new_scene("env1", seed)
    return TwinTopViewSensor(twin, feature_spec(cfg), method="boxes").observe()


@pytest.mark.parametrize("nets, words", [
    (["q_push_target", "q_push_obstacle"], "Q-value nan"),
    (["actor"], "push_target action [nan, nan]"),
    (["regressor"], "push_obstacle action [nan]"),
])
def test_a_decision_from_numbers_that_are_not_finite_is_refused_never_a_push(spec, tmp_path, nets, words):
    from policies.push import Invalid

    d = _overflowing(SHIPPED / "tso-env1", tmp_path / "b", nets)
    agent = load_agent(d, spec)  # the weights are finite: the bundle loads
    dec = agent.decide(_observation())
    assert isinstance(dec.push, Invalid) and dec.refused.startswith("decision not finite: ") and words in dec.refused
    assert dec.refusal() == dec.refused
    line = json.dumps(dec.to_dict(), allow_nan=False)  # the record's line: nulls, not NaN
    assert json.loads(line)["refused"] == dec.refused


def test_any_agents_decision_with_a_nan_is_refused_and_recorded_as_null():
    from policies.agents.base import Decision
    from policies.push import Invalid

    d = Decision("push_target", (math.nan, 0.05), Invalid("push_target", "x"), {"push_target": math.inf})
    assert d.refusal() == "decision not finite: action push_target [nan, 0.05]; score push_target inf"
    out = d.to_dict()
    assert out["action"] == [None, 0.05] and out["scores"] == {"push_target": None}
    assert Decision("slide", (), Invalid("slide", "x"), {"slide": 0.5}).refusal() == ""


def test_run_refuses_a_nan_decision_exit_4_and_every_record_line_is_json(tmp_path, capsys):
    d = _overflowing(SHIPPED / "tso-env1", tmp_path / "b", ["q_push_target", "q_push_obstacle"])
    out = tmp_path / "run"
    rc = main(["run", "--fake", "--mode", "fingertip", "--policy", str(d), "--episodes", "2", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 4, err
    assert "episode 1: refused: decision not finite: " in err and "Q-value nan" in err and "Traceback" not in err

    def strict(text):
        return json.loads(text, parse_constant=lambda c: pytest.fail(f"bare {c} in a record"))

    steps = [strict(x) for x in (out / "steps.jsonl").read_text().splitlines()]
    assert len(steps) == 1 and steps[0]["refused"].startswith("decision not finite")
    assert steps[0]["decision"]["scores"]["push_target"] is None and "execution" not in steps[0]
    episodes = [strict(x) for x in (out / "episodes.jsonl").read_text().splitlines()]
    assert [e["outcome"] for e in episodes] == ["refused"]  # stopped for a person after the first
    summary = strict((out / "summary.json").read_text())
    assert summary["status"] == "attention" and summary["exit_code"] == 4
    for f in (out / "episode_000").glob("*.json"):
        strict(f.read_text())


def test_eval_counts_a_nan_decision_as_refused(tmp_path, capsys):
    d = _overflowing(SHIPPED / "tso-env1", tmp_path / "b", ["actor"])
    rc = main(["eval", "--policy", str(d), "--episodes", "2", "--json"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    res = json.loads(cap.out.strip().splitlines()[-1])
    assert res["outcomes"]["refused"] == 2 and res["success_rate"] == 0.0


def test_train_evaluate_counts_a_nan_decision_as_refused_as_eval_does(spec, tmp_path):
    from policies.training.env import SingulationEnv
    from policies.training.evaluate import evaluate
    from tso_app.cell import episode_settings, make_twin
    from tso_app.config import load_config

    cfg = load_config(None)
    agent = load_agent(_overflowing(SHIPPED / "tso-env1", tmp_path / "b", ["actor"]), spec)
    env = SingulationEnv(make_twin(cfg, "fingertip", "env1"), spec, episode_settings(cfg, "env1"))
    res = evaluate(env, agent, 2, log=None)
    assert res["outcomes"]["refused"] == 2 and [e["actions"] for e in res["per_episode"]] == [1, 1]


# ---- JSON writers -----------------------------------------------------------------------------
def test_a_number_that_is_not_finite_never_reaches_a_record_as_a_bare_nan(tmp_path):
    from tso_app.runtime.record import NotFiniteError, RunRecord, dumps

    assert dumps({"a": np.float32(0.5), "b": np.arange(2)}) == '{"a": 0.5, "b": [0, 1]}'
    with pytest.raises(NotFiniteError, match=r"record: decision\.scores\.push_target = nan is not a finite number"):
        dumps({"decision": {"scores": {"push_target": math.nan}}})
    with pytest.raises(NotFiniteError, match=r"x\[1\]\[0\] = -inf"):
        dumps({"x": [1.0, np.array([-np.inf])]})
    r = RunRecord(tmp_path)
    r.begin_episode(0, {})
    with pytest.raises(NotFiniteError):
        r.log_step({"step": 0, "v": np.float32("inf")})
    r.close()
    assert (tmp_path / "steps.jsonl").read_text() == ""


def test_no_obstacle_left_is_written_as_null_not_infinity():
    from tso_app.runtime.app import Episode

    e = Episode(0, 0, gt_nearest=math.inf).to_dict()
    assert e["ground_truth_nearest_obstacle"] is None
    json.dumps(e, allow_nan=False)


# ---- row 5: the Gymnasium action ----------------------------------------------------------------
@pytest.mark.parametrize("primitive", [1.7, 1.0, True, np.bool_(False), math.nan, "1", None, np.array([1]), 3, -1])
def test_a_gym_primitive_that_is_not_a_whole_number_in_range_is_refused(cfg, primitive):
    from tso_app.cell import feature_spec
    from tso_app.gym.actions import ActionCodec

    codec = ActionCodec(feature_spec(cfg))
    with pytest.raises(ValueError, match="action primitive"):
        codec.decode({"primitive": primitive, "params": [0.1, 0.2]})


@pytest.mark.parametrize("params", [[True, False], ["0.1", "0.2"], [1j, 0], [[0.1, 0.2]], [0.1, math.inf], [0.1]])
def test_gym_params_that_are_not_finite_real_numbers_of_the_space_are_refused(cfg, params):
    from tso_app.cell import feature_spec
    from tso_app.gym.actions import ActionCodec

    codec = ActionCodec(feature_spec(cfg))
    with pytest.raises(ValueError, match="action params"):
        codec.decode({"primitive": 0, "params": params})


def test_gym_accepts_the_spaces_own_integers_and_refuses_extra_keys(cfg):
    from tso_app.cell import feature_spec
    from tso_app.gym.actions import ActionCodec

    codec = ActionCodec(feature_spec(cfg))
    for i in (1, np.int64(1), np.array(1, np.int32), np.uint8(1)):
        assert codec.decode({"primitive": i, "params": np.float32([0.5, 0.0])}).primitive == "push_obstacle"
    assert codec.decode(codec.space.sample()).primitive in codec.names
    with pytest.raises(ValueError, match="action must be"):
        codec.decode({"primitive": 0, "params": [0.0, 0.0], "extra": 1})


def test_gym_step_with_primitive_1_7_is_refused_and_moves_nothing():
    gymnasium = pytest.importorskip("gymnasium")
    import tso_app  # noqa: F401  (registers the environments)

    env = gymnasium.make("tso/Env1-v0")
    env.reset(seed=2)
    w = env.unwrapped.core.twin.world
    before = {n: w.object_pose(n) for n in w.object_names}
    with pytest.raises(ValueError, match="got 1.7"):
        env.step({"primitive": 1.7, "params": np.zeros(2)})
    assert env.unwrapped.core.steps == 0
    assert all(np.array_equal(before[n], w.object_pose(n)) for n in w.object_names)
