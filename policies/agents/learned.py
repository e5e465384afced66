"""The modular agent (paper, Fig. 2): encoder -> standardised latents -> high-level Q-value per
valid primitive -> the chosen primitive's actor -> Push.

- push-target: latent of V_push_target (standardised) + edge distances / 0.5 -> actor -> (theta, d)
- push-obstacle: latent of V_push_obstacle (standardised) -> regressor -> theta
- high level (SplitDQN): Q_k(latent_k, unit action_k) for each valid primitive; the largest wins.
  Invalid primitives are masked. Without Q-networks (the push-target-only ablations) the agent
  always pushes the target.

Option ``mask_unchanged_push_obstacle`` (a bundle's manifest "agent_options"): the policy is
deterministic, so a push-obstacle that moved nothing (the finger passed beside the obstacle)
would be chosen again in the same state until the step limit. With the option, a push-obstacle
right after a push-obstacle that left V_push_obstacle unchanged (mean absolute change below
UNCHANGED_TOL) is masked for that step, as the paper masks primitives that cannot change the
scene. Off unless the bundle asks for it.

The primitives' geometry can still refuse an action (push-target with no free start for the
finger): the agent then turns theta in steps of 360/32 deg, alternating sides, to the nearest
direction that has one, and says so in the Decision's note.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from policies.agents.base import Decision, valid_primitives
from policies.features import FeatureSpec, Observation
from policies.networks import EDGE_SCALE
from policies.primitives import action_spaces, push_obstacle, push_target
from policies.push import Invalid, Push

THETA_STEP = 2 * math.pi / 32
UNCHANGED_TOL = 2e-3


def resolve_push_target(obs, theta: float, d: float, spec, max_turns: int = 16):
    """(push, theta_used, turns): the push-target push along theta, or along the nearest theta
    +- k * THETA_STEP that has a free start; (Invalid, theta, -1) when none has."""
    first = push_target(obs, theta, d, spec)
    if isinstance(first, Push):
        return first, theta, 0
    for k in range(1, max_turns + 1):
        for sgn in (1, -1):
            th = math.remainder(theta + sgn * k * THETA_STEP, 2 * math.pi)
            p = push_target(obs, th, d, spec)
            if isinstance(p, Push):
                return p, th, k
    return first, theta, -1


def actor_input(z_t: torch.Tensor, edge_distances) -> torch.Tensor:
    """The push-target actor's input: standardised latent + 4 edge distances / 0.5."""
    e = torch.as_tensor(np.asarray(edge_distances, dtype=np.float32) / EDGE_SCALE).reshape(-1, 4)
    return torch.cat([z_t, e.to(z_t.dtype)], dim=1)


class LearnedAgent:
    """decide(obs) -> Decision. ``nets`` holds torch modules: encoder, std_push_target,
    std_push_obstacle, actor, regressor, and q_push_target / q_push_obstacle (optional)."""

    def __init__(self, spec: FeatureSpec, nets: dict, name: str = "tso", seed: int = 0,
                 mask_unchanged_push_obstacle: bool = False):
        self.spec = spec
        self.nets = {k: v.eval() for k, v in nets.items()}
        self.name = name
        self.spaces = action_spaces(spec)
        self.high_level = "q_push_target" in nets and "q_push_obstacle" in nets
        self.mask_unchanged_push_obstacle = bool(mask_unchanged_push_obstacle)
        self._last: tuple[str, np.ndarray] | None = None

    def reseed(self, seed: int) -> None:  # deterministic; a new episode forgets the last push
        self._last = None

    def _unchanged_after_push_obstacle(self, obs: Observation) -> bool:
        if not self.mask_unchanged_push_obstacle or self._last is None or self._last[0] != "push_obstacle":
            return False
        return float(np.mean(np.abs(obs.V_push_obstacle - self._last[1]))) < UNCHANGED_TOL

    def decide(self, obs: Observation) -> Decision:
        d = self._decide(obs)
        self._last = (d.primitive, np.array(obs.V_push_obstacle, copy=True))
        return d

    @torch.no_grad()
    def latents(self, obs: Observation) -> dict[str, torch.Tensor]:
        n = self.nets
        V = np.stack([obs.V_push_target, obs.V_push_obstacle]).astype(np.float32)
        z = n["encoder"](torch.from_numpy(V)[:, None])
        return {"push_target": n["std_push_target"](z[:1]), "push_obstacle": n["std_push_obstacle"](z[1:])}

    @torch.no_grad()
    def _decide(self, obs: Observation) -> Decision:
        spec, n = self.spec, self.nets
        valid = valid_primitives(obs, spec)
        valid["slide"] = False  # not trained here (Env-1/2 bundles)
        masked = ""
        if valid["push_obstacle"] and self._unchanged_after_push_obstacle(obs):
            valid["push_obstacle"] = False
            masked = "; push-obstacle masked (the last one changed nothing)"
        z = self.latents(obs)
        u_t = n["actor"](actor_input(z["push_target"], obs.edge_distances))
        theta_t, d_t = (float(v) for v in self.spaces["push_target"].from_unit(u_t[0].numpy()))
        scores: dict[str, float] = {}
        theta_o = None
        if valid["push_obstacle"] and "regressor" in n:
            theta_o = float(n["regressor"].angle(z["push_obstacle"])[0])
        else:
            valid["push_obstacle"] = False
        chosen = "push_target"
        if self.high_level:
            scores["push_target"] = float(n["q_push_target"](z["push_target"], u_t)[0])
            if valid["push_obstacle"]:
                a_o = torch.tensor([[theta_o / math.pi]], dtype=torch.float32)
                scores["push_obstacle"] = float(n["q_push_obstacle"](z["push_obstacle"], a_o)[0])
                if scores["push_obstacle"] > scores["push_target"]:
                    chosen = "push_obstacle"
        if chosen == "push_obstacle":
            return Decision("push_obstacle", (theta_o,), push_obstacle(obs, theta_o, spec), scores, valid,
                            "high level: push-obstacle")
        push, th, turns = resolve_push_target(obs, theta_t, d_t, spec)
        note = ("high level: push-target" if self.high_level else "push-target only") + masked
        if turns > 0:
            note += f"; theta turned {math.degrees(th - theta_t):+.0f} deg to a free start"
        elif turns < 0:
            note += "; no free start in any direction"
        return Decision("push_target", (th, d_t), push, scores, valid, note)
