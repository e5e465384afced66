"""Table I's pieces: the evaluation protocols, the fall guard, the Wilson intervals and the
table command's rows beside the paper's figures."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from policies.agents.learned import chain_length, guard_push_target, predicted_target_centre
from policies.features import observe
from policies.outcome import StepFacts, episode_outcome
from policies.primitives import push_target
from policies.push import Push
from tests.conftest import REPO_ROOT, tso_env1_with_options
from tests.synthetic import Box, default_spec, rasterize
from tso_app.cli import main
from tso_app.evaluation.paper import TABLE_I
from tso_app.evaluation.table import wilson

SPEC = default_spec()


def _observe(*boxes):
    """The exact features of boxes on the table (no walls)."""
    return observe(*rasterize(list(boxes), SPEC.grid()), SPEC.grid(), SPEC, walls=False)


def test_an_empty_push_fails_only_under_the_paper_random_rules():
    f = StepFacts(actions=1, max_steps=15, moved=0.0004, singulated_ground_truth=False, fell=False)
    assert episode_outcome(f, rules="tso") is None
    out = episode_outcome(f, rules="paper-random")
    assert out.outcome == "empty" and "0.40 mm" in out.reason
    moved = StepFacts(actions=1, max_steps=15, moved=0.002, singulated_ground_truth=False, fell=False)
    assert episode_outcome(moved, rules="paper-random") is None
    with pytest.raises(ValueError, match="unknown protocol"):
        episode_outcome(f, rules="paper")


def test_wilson_interval_numbers():
    lo, hi = wilson(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    lo, hi = wilson(979, 1000)
    assert lo == pytest.approx(0.9680, abs=2e-4) and hi == pytest.approx(0.9863, abs=2e-4)
    assert wilson(0, 20)[0] == 0.0 and wilson(20, 20)[1] == 1.0


def test_the_fall_guard_shortens_a_push_that_would_leave_the_target_near_the_edge():
    # A lone target 10 cm from the +x edge (the table is 0.5 m across), pushed 10 cm toward it:
    # its centre would end 10 cm + fingertip radius + its half size further on.
    obs = _observe(Box((0.15, 0.0), (0.015, 0.015, 0.01)))
    p = push_target(obs, 0.0, 0.10, SPEC)
    assert isinstance(p, Push)
    assert predicted_target_centre(obs, p, SPEC)[0] > 0.25 - 0.04  # unguarded: within 4 cm of the edge
    g = guard_push_target(obs, p, SPEC, 0.04)
    assert isinstance(g, Push) and g.action[1] == pytest.approx(0.04, abs=2e-3)  # 0.15 + d + 0.02 <= 0.21
    assert predicted_target_centre(obs, g, SPEC)[0] <= 0.25 - 0.04 + 1e-9
    # Pushed away from the edge, nothing changes; with no room at all, the guard refuses.
    away = push_target(obs, math.pi, 0.10, SPEC)
    assert guard_push_target(obs, away, SPEC, 0.04) is away
    assert guard_push_target(obs, p, SPEC, 0.09) is None


def test_the_chain_rule_counts_an_obstacle_the_finger_shoves_into_the_target():
    # An obstacle 3 cm long 1 cm behind the target: too close for the finger to start between
    # them, so the push starts behind the obstacle and shoves it into the target, which ends
    # the obstacle's length further on than the plain prediction says.
    target = Box((0.10, 0.0), (0.015, 0.015, 0.01))
    obstacle = Box((0.06, 0.0), (0.015, 0.03, 0.01), rgba=(0.2, 0.6, 0.2, 1.0))
    obs = _observe(target, obstacle)
    p = push_target(obs, 0.0, 0.10, SPEC)
    assert isinstance(p, Push) and p.segments[0][0][0] < 0.045  # the start is behind the obstacle
    plain, chained = predicted_target_centre(obs, p, SPEC), predicted_target_centre(obs, p, SPEC, chain=True)
    assert chained[0] - plain[0] == pytest.approx(0.03, abs=SPEC.pixel_size + 1e-9)
    assert chained[1] == plain[1]
    g, gc = guard_push_target(obs, p, SPEC, 0.04), guard_push_target(obs, p, SPEC, 0.04, chain=True)
    assert isinstance(gc, Push) and gc.action[1] < g.action[1] - 0.02  # shortened by the obstacle's length
    assert predicted_target_centre(obs, gc, SPEC, chain=True)[0] <= 0.25 - 0.04 + 1e-9
    # Nothing in the path: the chain adds nothing.
    lone = _observe(target)
    q = push_target(lone, 0.0, 0.10, SPEC)
    start, back = q.segments[0][0][:2], np.array([0.085, 0.0])
    assert chain_length(lone, start, back, np.array([1.0, 0.0]), SPEC) == 0.0


def test_the_chain_rule_refuses_a_push_along_an_edge_inside_the_margin():
    # The target already 3 cm from the +y edge (inside the 4 cm margin band), pushed along it:
    # no length brings its centre back inside, which the plain guard let through.
    obs = _observe(Box((0.0, 0.22), (0.015, 0.015, 0.01)))
    along = push_target(obs, 0.0, 0.05, SPEC)
    assert isinstance(along, Push)
    assert isinstance(guard_push_target(obs, along, SPEC, 0.04), Push)
    assert guard_push_target(obs, along, SPEC, 0.04, chain=True) is None
    inward = push_target(obs, -math.pi / 2, 0.05, SPEC)  # toward the centre: it stays
    assert guard_push_target(obs, inward, SPEC, 0.04, chain=True) is inward


def test_the_chain_rule_is_on_in_the_shipped_tso_bundles_and_can_be_turned_off(tmp_path):
    """On in tso-env1, tso-env2 and tso-walls-3; off from [policy] agent_options or a manifest.
    A lone target 3 cm from the +x edge: without the rule tso-env1 turns theta to a push that
    leaves its centre inside the margin band, with it to one that leaves it outside the band no more."""
    from policies.bundle import load_agent
    from tso_app.cell.agents import make_agent
    from tso_app.config import apply_overrides, load_config, parse_override

    for name in ("tso-env1", "tso-env2", "tso-walls-3"):
        assert load_agent(REPO_ROOT / "policies/exported" / name, SPEC).fall_guard_chain is True, name
    cfg = load_config()
    shipped = make_agent(cfg, SPEC, None, None)[0]
    assert shipped.fall_guard_chain is True
    off = apply_overrides(cfg, *parse_override("policy.agent_options={fall_guard_chain=false}"))
    plain, desc = make_agent(off, SPEC, None, None)
    assert plain.fall_guard_chain is False and desc.endswith("fall_guard_chain=False)")
    assert load_agent(tso_env1_with_options(tmp_path, "plain", fall_guard_chain=False), SPEC).fall_guard_chain is False
    assert load_agent(tso_env1_with_options(tmp_path, "unset", fall_guard_chain=None), SPEC).fall_guard_chain is False
    obs = _observe(Box((0.22, 0.0), (0.015, 0.015, 0.01)))
    before, after = plain.decide(obs), shipped.decide(obs)
    assert before.primitive == after.primitive == "push_target"
    assert predicted_target_centre(obs, before.push, SPEC)[0] > 0.25 - 0.04  # the plain guard let it through
    assert predicted_target_centre(obs, after.push, SPEC, chain=True)[0] <= 0.25 - 0.04 + 1e-9


def test_table_rows_carry_protocol_intervals_and_the_papers_figures(capsys):
    assert main(["table", "--rows", "Random/env1,Heuristic/env1", "--episodes", "3", "--seed", "7",
                 "--workers", "1", "--json"]) == 0
    captured = capsys.readouterr()
    out = captured.out
    rows = {(r["policy"], r["env"]): r for r in json.loads(out.strip().splitlines()[-1])["rows"]}
    rnd, heur = rows[("Random", "env1")], rows[("Heuristic", "env1")]
    assert rnd["protocol"] == "paper-random" and heur["protocol"] == "tso"
    for r in (rnd, heur):
        assert r["episodes"] == 3 and sum(r["outcomes"].values()) == 3
        lo, hi = r["success_rate_95"]
        assert lo <= r["success_rate"] <= hi
        assert {"policy", "env", "protocol", "episodes", "success_rate", "mean_actions", "std_actions",
                "outcomes", "paper"} <= set(r)
    paper = TABLE_I[("Random", "env1")]
    assert rnd["paper"]["success_rate"] == pytest.approx(paper.success / 100)
    assert rnd["gap"]["success_rate"] == pytest.approx(rnd["success_rate"] - paper.success / 100)
    assert heur["paper"] is None  # not a paper row
    assert "GTI" in captured.out + captured.err  # the footer says why GTI is left out


def test_every_table_bundle_is_committed_and_loads():
    from policies.bundle import load_agent
    from tso_app.cell import feature_spec
    from tso_app.config import load_config
    from tso_app.evaluation.table import ROWS

    spec = feature_spec(load_config(None))
    bundles = {r.bundle for r in ROWS if r.bundle}
    assert bundles == {"tso-env1", "sdqn-env1", "push-target-asym-env1", "push-target-sym-env1", "tso-env2",
                       "tso-walls-3"}
    for b in sorted(bundles):
        agent = load_agent(f"policies/exported/{b}", spec)
        assert agent.name == b
    assert "slide" in load_agent("policies/exported/tso-walls-3", spec).primitives
