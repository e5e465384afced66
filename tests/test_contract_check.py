"""The contract for ``check`` (issue 31): its pushes are the App's pushes. A decision the App
refuses (numbers that are not finite: Decision.refusal) or cannot carry out (an Invalid push,
out of range) fails the step before anything is planned or moved; the check exits 4."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

from policies.agents.heuristic import HeuristicAgent
from policies.push import Invalid
from tso_app.cli import main
from tso_app.runtime.execution import ArmExecution


def _spoiled(decision, how: str):
    if how == "nan action":  # still a Push: only the numbers say it must not move
        return dataclasses.replace(decision, action=(math.nan,) + tuple(decision.action[1:]))
    if how == "inf score":
        return dataclasses.replace(decision, scores={decision.primitive: math.inf})
    return dataclasses.replace(decision, push=Invalid(decision.primitive, "p1 outside the table"))


@pytest.mark.parametrize("how, says", [
    ("nan action", "is refused: decision not finite: action "),
    ("inf score", "is refused: decision not finite: score "),
    ("invalid", "which is invalid here: p1 outside the table"),
])
def test_check_refuses_the_real_push_the_app_would_refuse(tmp_path, capsys, monkeypatch, how, says):
    decide = HeuristicAgent.decide
    calls, moved = [], []

    def spoil_the_second(self, obs):  # step 6 (dry run) gets a good one, step 8 (real push) not
        calls.append(1)
        d = decide(self, obs)
        return d if len(calls) == 1 else _spoiled(d, how)

    monkeypatch.setattr(HeuristicAgent, "decide", spoil_the_second)
    for name in ("plan", "execute"):
        real = getattr(ArmExecution, name)
        monkeypatch.setattr(ArmExecution, name, lambda self, *a, _n=name, _f=real: moved.append(_n) or _f(self, *a))
    out = tmp_path / "check"
    rc = main(["check", "--fake", "--yes", "--push", "--baseline", "heuristic", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 4 and len(calls) == 2, err
    line = err.strip().splitlines()[-1]
    assert line.startswith("tso-app check: step 8 (real_push) failed: the agent") and says in line, line
    assert moved == []  # nothing planned or executed for the refused push
    steps = json.loads((out / "report.json").read_text())["steps"]
    assert [s["passed"] for s in steps] == [True] * 7 + [False] and says in steps[-1]["detail"]
