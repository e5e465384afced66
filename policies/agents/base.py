"""The agent interface and the Decision it returns."""

from __future__ import annotations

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

    def to_dict(self) -> dict:
        out = {
            "primitive": self.primitive,
            "action": [float(a) for a in self.action],
            "scores": {k: float(v) for k, v in self.scores.items()},
            "valid": self.valid,
            "note": self.note,
        }
        if isinstance(self.push, Push):
            out["push"] = {"segments": [s.round(5).tolist() for s in self.push.segments]}
        else:
            out["invalid"] = self.push.reason
        return out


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
