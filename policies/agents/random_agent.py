"""The paper's Random baseline: a random valid primitive with a uniformly random action."""

from __future__ import annotations

import numpy as np

from policies.agents.base import Decision, valid_primitives
from policies.features import FeatureSpec, Observation
from policies.primitives import action_spaces, push_obstacle, push_target, slide


class RandomAgent:
    name = "random"

    def __init__(self, spec: FeatureSpec, seed: int = 0):
        self.spec = spec
        self.rng = np.random.default_rng(seed)
        self.spaces = action_spaces(spec)

    def reseed(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def decide(self, obs: Observation) -> Decision:
        valid = valid_primitives(obs, self.spec)
        choices = [p for p, ok in valid.items() if ok]
        primitive = choices[int(self.rng.integers(len(choices)))]
        space = self.spaces[primitive]
        action = tuple(float(a) for a in self.rng.uniform(space.low, space.high)) if space.dim else ()
        if primitive == "push_target":
            push = push_target(obs, action[0], action[1], self.spec)
        elif primitive == "push_obstacle":
            push = push_obstacle(obs, action[0], self.spec)
        else:
            push = slide(obs, self.spec, obs.walls)
        return Decision(primitive, action, push, {}, valid, "uniform random")
