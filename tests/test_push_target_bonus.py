"""The agent option push_target_q_bonus: the high level takes another primitive over
push-target only when its Q-value beats push-target's by more than the bonus
(policies.agents.learned, policies.bundle, [policy] agent_options)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from policies.bundle import BundleError, load_agent
from policies.features import observe
from tests.conftest import REPO_ROOT, tso_env1_with_options
from tests.synthetic import Box, default_spec, obstacle, rasterize

SPEC = default_spec()
GRID = SPEC.grid()
BUNDLE = REPO_ROOT / "policies/exported/tso-env1"


class FixedQ(torch.nn.Module):
    """A Q-network that answers one value whatever it is shown."""

    def __init__(self, value: float):
        super().__init__()
        self.value = float(value)

    def forward(self, z, u):
        return torch.full((z.shape[0], 1), self.value)


def _scene():
    boxes = [Box((0.0, 0.0), (0.03, 0.02, 0.015)), obstacle((0.065, 0.0), (0.03, 0.03, 0.02), 0),
             obstacle((-0.065, 0.0), (0.03, 0.03, 0.02), 1)]
    return observe(*rasterize(boxes, GRID), GRID, SPEC, walls=False)


def _bundle(tmp_path, **options):
    """tso-env1 with no bonus of its own, then ``options``."""
    return tso_env1_with_options(tmp_path, "b", **{"push_target_q_bonus": None, **options})


def _with_push_obstacle_ahead(agent, obs, ahead: float):
    """The agent with push-obstacle's Q fixed at push-target's own Q on ``obs`` plus ``ahead``."""
    q_pt = agent.decide(obs).scores["push_target"]
    agent.nets[agent.primitives["push_obstacle"].q] = FixedQ(q_pt + ahead)
    agent.reseed(0)
    return q_pt


@pytest.mark.parametrize("bonus, expected", [(0.0, "push_obstacle"), (0.04, "push_obstacle"), (0.06, "push_target")])
def test_push_obstacle_must_beat_push_target_by_more_than_the_bonus(tmp_path, bonus, expected):
    obs = _scene()
    plain = load_agent(_bundle(tmp_path / "plain"), SPEC)
    assert plain.push_target_bonus == 0.0
    pt_alone = plain.decide(obs)
    assert pt_alone.primitive == "push_target"  # the networks' own choice here
    agent = load_agent(_bundle(tmp_path, push_target_q_bonus=bonus), SPEC)
    assert agent.push_target_bonus == bonus
    q_pt = _with_push_obstacle_ahead(agent, obs, 0.05)
    d = agent.decide(obs)
    assert d.primitive == expected
    # The decision keeps the networks' values, not the bonus-raised one.
    assert d.scores["push_target"] == pytest.approx(q_pt) and d.scores["push_obstacle"] == pytest.approx(q_pt + 0.05)
    if expected == "push_target":
        assert "push-target over push-obstacle by its Q bonus (0.06)" in d.note
        assert d.action == pt_alone.action  # the same push as when chosen outright
        assert all(np.array_equal(a, b) for a, b in zip(d.push.segments, pt_alone.push.segments))
    else:
        assert "Q bonus" not in d.note


def test_the_shipped_bundle_asks_for_the_bonus_and_the_config_sets_another():
    from tso_app.cell.agents import make_agent
    from tso_app.config import apply_overrides, load_config, parse_override

    cfg = load_config()
    assert load_agent(BUNDLE, SPEC).push_target_bonus == 0.1  # tso-env1's manifest (docs/results.md, Fewer actions)
    assert make_agent(cfg, SPEC, None, None)[0].push_target_bonus == 0.1
    off = apply_overrides(cfg, *parse_override("policy.agent_options={push_target_q_bonus=0.0}"))
    agent, desc = make_agent(off, SPEC, None, None)
    assert agent.push_target_bonus == 0.0 and agent.fall_guard == 0.04  # the bundle's own guard kept
    assert desc.endswith("tso-env1, push_target_q_bonus=0.0)")
    # tso-walls-3 asks for it too (docs/results.md, Walls and slide); the other bundles do not.
    walls3 = json.loads((REPO_ROOT / "policies/exported/tso-walls-3/manifest.json").read_text())
    assert walls3["agent_options"]["push_target_q_bonus"] == 0.1
    for name in ("tso-env2", "tso-env1-robust"):
        m = json.loads((REPO_ROOT / "policies/exported" / name / "manifest.json").read_text())
        assert "push_target_q_bonus" not in m["agent_options"]


@pytest.mark.parametrize("value", [-0.1, 1.5, float("nan"), float("inf"), "0.1", True])
def test_a_bundle_refuses_a_bonus_out_of_range(tmp_path, value):
    with pytest.raises(BundleError) as e:
        load_agent(_bundle(tmp_path, push_target_q_bonus=value), SPEC)
    assert e.value.field == "agent_options" and "push_target_q_bonus (0 to 1)" in str(e.value)


def test_the_command_line_refuses_a_bonus_out_of_range(capsys):
    from tso_app.cli import main

    assert main(["eval", "--episodes", "1", "--set", "policy.agent_options={push_target_q_bonus=2.0}"]) == 2
    err = capsys.readouterr().err
    assert "agent_options.push_target_q_bonus" in err and "<= 1" in err and len(err.strip().splitlines()) == 1


def test_train_export_gives_the_bundle_the_bonus_it_is_told(tmp_path, capsys):
    import argparse

    from tso_app.cli import main
    from tso_app.commands.train import add_arguments, export_agent_options

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert export_agent_options(parser.parse_args(["export", "--push-target-q-bonus", "0.1"])) == {
        "mask_unchanged_push_obstacle": True, "push_target_q_bonus": 0.1}
    assert "push_target_q_bonus" not in export_agent_options(parser.parse_args(["export"]))  # 0: off, left out
    # The chain's tso-env1 export (docs/results.md, Learned policy): the options the shipped manifest has, besides the margin.
    shipped = json.loads((BUNDLE / "manifest.json").read_text())["agent_options"]
    chain = export_agent_options(parser.parse_args(["all", "--push-target-q-bonus", "0.1", "--roll-guard", "25",
                                                    "--fall-guard-chain"]))
    assert chain == {k: shipped[k] for k in ("mask_unchanged_push_obstacle", "push_target_q_bonus", "roll_guard_per_radius",
                                             "fall_guard_chain")}
    assert "fall_guard_chain" not in export_agent_options(parser.parse_args(["export"]))  # off unless asked
    for bad in ("1.5", "-0.1", "nan"):
        assert main(["train", "export", "--out", str(tmp_path / "w"), "--push-target-q-bonus", bad]) == 2
        assert "--push-target-q-bonus" in capsys.readouterr().err
    assert not (tmp_path / "w").exists()
