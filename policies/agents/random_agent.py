"""The paper's Random baseline: a random valid primitive with a uniformly random action."""

from __future__ import annotations

import numpy as np

from policies.agents.base import Decision, valid_primitives
from policies.features import FeatureSpec, Observation
from policies.primitives import REGISTRY


class RandomAgent:
    name = "random"

    def __init__(self, spec: FeatureSpec, seed: int = 0):
        self.spec = spec
        self.rng = np.random.default_rng(seed)

    def reseed(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def decide(self, obs: Observation) -> Decision:
        valid = valid_primitives(obs, self.spec)
        choices = [p for p, ok in valid.items() if ok]
        name = choices[int(self.rng.integers(len(choices)))]
        prim = REGISTRY[name]
        space = prim.action_space(self.spec)
        action = tuple(float(a) for a in self.rng.uniform(space.low, space.high)) if space.dim else ()
        return Decision(name, action, prim.push(obs, action, self.spec), {}, valid, "uniform random")
