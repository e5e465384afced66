"""The agent interface and the Decision it returns."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

from policies.features import FeatureSpec, Observation
from policies.primitives import REGISTRY
from policies.primitives import valid_primitives as _valid
from policies.push import Invalid, Push


@dataclass
class Decision:
    """What an agent chose: the primitive, its action, the resulting push (or why it is
    invalid), and the scores it compared (Q-values for the learned agent)."""

    primitive: str
    action: tuple[float, ...]
    push: Push | Invalid
    scores: dict[str, float] = field(default_factory=dict)
    valid: dict[str, bool] = field(default_factory=dict)
    note: str = ""
    # Why this decision must not be carried out ("" if it may): the agent's numbers are not
    # finite. The app refuses it as it refuses a plan (the episode ends "refused"; run: exit 4).
    refused: str = ""

    def refusal(self) -> str:
        """Why the decision is refused ("" if it is not): the agent's own reason, or any
        action parameter or score that is not a finite number (whichever agent made it)."""
        if self.refused:
            return self.refused
        bad = [f"action {self.primitive} {[float(a) for a in self.action]}"] if not _all_finite(self.action) else []
        bad += [f"score {k} {float(v)}" for k, v in self.scores.items() if not _all_finite([v])]
        return "decision not finite: " + "; ".join(bad) if bad else ""

    def to_dict(self) -> dict:
        """For the record: a number that is not finite is written as null (JSON has no NaN);
        ``refused`` then says which it was."""
        out = {
            "primitive": self.primitive,
            "action": [_finite_or_none(a) for a in self.action],
            "scores": {k: _finite_or_none(v) for k, v in self.scores.items()},
            "valid": self.valid,
            "note": self.note,
        }
        if self.refusal():
            out["refused"] = self.refusal()
        if isinstance(self.push, Push):
            out["push"] = {"segments": [s.round(5).tolist() for s in self.push.segments]}
        else:
            out["invalid"] = self.push.reason
        return out


def _all_finite(values) -> bool:
    return all(math.isfinite(float(v)) for v in values)


def _finite_or_none(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


class Agent(Protocol):
    name: str

    def decide(self, obs: Observation) -> Decision: ...


def valid_primitives(obs: Observation, spec: FeatureSpec, names=None) -> dict[str, bool]:
    """Which primitives (every registered one, or those named) can change the scene, by each
    primitive's own validity test (push-target always, push-obstacle with an accessible taller
    obstacle, slide only near a wall)."""
    return _valid(obs, spec, names)


def describe_action(primitive: str, action, spec: FeatureSpec) -> str:
    """The action in a person's units ("theta=  30.0 deg d= 5.0 cm"); "" for none."""
    p = REGISTRY.get(primitive)
    return p.action_space(spec).describe(action) if p is not None and len(action) else ""
