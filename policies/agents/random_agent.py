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


class PaperRandomAgent(RandomAgent):
    """The Random agent of the paper's Table I, as the authors' code of that time had it:
    push-target or push-obstacle 50/50 whatever their validity, with a uniformly random
    action. An invalid push-obstacle still runs: from above the target centre, INVALID_PUSH_M
    along theta (it often moves nothing; under the paper-random protocol that ends the episode).
    Used with ``policies.outcome.PROTOCOLS["paper-random"]``."""

    name = "random (paper rules)"
    INVALID_PUSH_M = 0.10

    def decide(self, obs: Observation) -> Decision:
        from policies.primitives.base import segment, unit
        from policies.primitives.push_obstacle import push_height_above_top
        from policies.push import Push

        valid = valid_primitives(obs, self.spec)
        name = ("push_target", "push_obstacle")[int(self.rng.integers(2))]
        prim = REGISTRY[name]
        space = prim.action_space(self.spec)
        action = tuple(float(a) for a in self.rng.uniform(space.low, space.high))
        if name == "push_obstacle" and not valid["push_obstacle"]:
            z = obs.target_height + push_height_above_top(self.spec)  # where a valid push-obstacle runs
            p1 = np.asarray(obs.target_xy, float)
            push = Push(name, action, (segment([p1, p1 + self.INVALID_PUSH_M * unit(action[0])], z),))
            return Decision(name, action, push, {}, valid, "uniform random; push-obstacle invalid, run anyway")
        return Decision(name, action, prim.push(obs, action, self.spec), {}, valid, "uniform random (50/50)")
