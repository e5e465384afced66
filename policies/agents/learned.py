"""The modular agent (paper, Fig. 2): encoder -> standardised latent per primitive -> a
high-level Q-value per valid primitive -> the chosen primitive's policy -> Push.

Which networks serve which primitive comes from the bundle (``manifest["primitives"]``, see
``policies.bundle``): for each primitive the latent standardiser of its visual state, its
policy (absent for a primitive without parameters, e.g. slide) and its Q-network (absent in
the push-target-only ablations, which always push the target). The primitives themselves
(validity, visual state, geometry) come from ``policies.primitives.REGISTRY``, so the agent
works for any registered primitive a bundle was trained with, and never offers one it was not.

- policy: ``policy_action(latent, edge_distances)`` -> a unit action in [-1, 1]^dim, mapped to
  the primitive's action space (push-target: the actor on latent + edges / 0.5 -> (theta, d);
  push-obstacle: the regressor -> theta);
- high level (SplitDQN): Q_k(latent_k, unit action_k) for each valid primitive; the largest
  wins. Invalid primitives are masked.

Option ``mask_unchanged_push_obstacle`` (a bundle's manifest "agent_options"): the policy is
deterministic, so a push-obstacle that moved nothing (the finger passed beside the obstacle)
would be chosen again in the same state until the step limit. With the option, a
push-obstacle right after a push-obstacle that left V_push_obstacle unchanged (mean absolute
change below UNCHANGED_TOL) is masked for that step, as the paper masks primitives that
cannot change the scene. Off unless the bundle asks for it.

A primitive's geometry can still refuse an action (push-target with no free start for the
finger): for a primitive with a "theta", the agent then turns theta in steps of 360/32 deg,
alternating sides, to the nearest direction that has one, and says so in the Decision's note.

Option ``fall_guard`` (m; a bundle's agent option ``fall_guard_margin``, 0 = off): a
push-target whose target would end closer than this to a table edge (or beyond it) is
shortened, or, if no length keeps the target on the table, refused like one with no free
start (theta turns). Most of the learned agent's failures were targets pushed off the table.

Option ``fall_guard_chain`` (a bundle's agent option; off when a manifest leaves it out): the fall guard's
prediction also counts the obstacles in the finger's path before the target, which the finger
shoves into it (a push-target started behind an obstacle moves the target that much further
than the finger), and it refuses a push that leaves the predicted centre inside the margin band
along an axis that shortening cannot fix (a target already near one edge pushed along it). On in
tso-env1, tso-env2 and tso-walls-3; docs/sim-to-real.md has what it measured.

Option ``roll_per_radius`` (a bundle's agent option ``roll_guard_per_radius``, 0 = off): when
the target looks like a cylinder or capsule lying on its side (policies.rolling.roll_axis), a
push-target sends it rolling on across its axis after the finger stops, this many radii at the
push speed (times the square of the push's share across the axis). The fall guard then checks
where the roll ends, so a push across the axis toward a near edge is shortened or refused
(theta turns, often to a push along the axis, which slides it). A box is never a roller: the
option changes nothing on the plain twin. tso-env1 runs with 25 (policies.rolling says why).

Option ``fallback`` (a bundle's agent option ``fallback_when_unusable``, off unless asked): when
the high level's choice has no usable action in any direction (a push-target boxed in on every
side, so the step would be wasted as an invalid action), the next valid primitive by Q-value
that has one is taken instead, and the note says so. Without it the agent repeats the same
unusable choice until the step limit in such a state (it is deterministic).

Option ``turn_after_blocked`` (a bundle's agent option ``turn_after_blocked_push``, off unless
asked): the policy is deterministic, so a push-target that the target did not follow (a finger
jammed on an obstacle before it, which the push guard ends; a finger that slid past) would be
chosen again in the same state until the step limit. With the option, after a push-target that
moved the target (as seen, ``obs.target_xy``) less than BLOCKED_SHARE of its length, the next
push-target counts every direction within BLOCKED_TURN of the blocked one as refused, so theta
turns to the nearest other usable one, and the note says so.

Option ``push_target_bonus`` (a bundle's agent option ``push_target_q_bonus``, 0 = off): the
high level picks another primitive over push-target only when its Q-value beats push-target's
by more than this (Q units; the Decision keeps the networks' own values, and the note says when
the bonus decided). tso-env1 and tso-walls-3 run with 0.1: fewer actions for a little success
(docs/results.md, Fewer actions).
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from typing import NamedTuple

import numpy as np
import torch

from policies.agents.base import Decision, valid_primitives
from policies.features import FeatureSpec, Observation
from policies.networks import EDGE_SCALE
from policies.primitives import REGISTRY
from policies.push import Invalid, Push
from policies.rolling import Roller, roll_axis

THETA_STEP = 2 * math.pi / 32
UNCHANGED_TOL = 5e-3  # mean |change| of V_push_obstacle; a D415 frame-to-frame noise alone changes it by ~2.5e-3
# A push-target whose target moved less than this share of the push's length was blocked; the
# next push-target avoids directions within BLOCKED_TURN of it (option turn_after_blocked).
BLOCKED_SHARE = 0.3
BLOCKED_TURN = math.radians(45.0)


@contextmanager
def one_thread():
    """Run torch on one thread inside (and restore the count after). A decision's networks
    see a batch of two 128 x 128 images and one latent per head: too little to share, and
    on a busy machine torch's waiting threads stretched a 3 ms decision to 150 ms and more.
    The numbers do not depend on the thread count."""
    n = torch.get_num_threads()
    if n == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


class _LastDecision(NamedTuple):
    """What the agent remembers of its last decision (the options that look back use it)."""

    primitive: str
    V_push_obstacle: np.ndarray
    target_xy: np.ndarray
    action: tuple
    pushed: bool  # it had a usable push


class PrimitiveNets(NamedTuple):
    """The networks of one primitive in a bundle (names of ``nets`` entries)."""

    latent: str  # the Standardizer of its visual state's latent
    policy: str | None  # None for a primitive without parameters
    q: str | None  # None without a high level


def predicted_target_centre(obs, push: Push, spec, chain: bool = False) -> np.ndarray:
    """Where a push-target leaves the target's centre (xy): the finger ends at p2 touching the
    target's back face, so the centre is the fingertip radius plus the target's extent behind
    its centre further along the push. ``chain``: obstacles in the finger's path before the
    target (chain_length) end up between the finger and the target, which travels that much
    further."""
    seg = push.segments[0]
    p1, p2 = seg[0, :2], seg[-1, :2]
    u = (p2 - p1) / max(float(np.linalg.norm(p2 - p1)), 1e-9)
    c = np.asarray(obs.target_xy, float)
    back = float(np.max((obs.target_hull - c) @ -u)) if len(obs.target_hull) else obs.target_half_size
    extra = chain_length(obs, p1, c - back * u, u, spec) if chain else 0.0
    return p2 + (spec.fingertip_radius + back + extra) * u


def chain_length(obs, p1: np.ndarray, back: np.ndarray, u: np.ndarray, spec) -> float:
    """m of the finger's path from the push start ``p1`` toward the target's back point ``back``
    (along unit ``u``) that obstacles fill, in the finger's corridor (the fingertip's width):
    a push-target started behind an obstacle shoves it into the target, and the target then
    ends that much further on than the finger. Read from the heightmap in cell steps."""
    step = obs.grid.pixel_size
    span = float(np.dot(np.asarray(back, float) - p1, u))
    if span <= step:
        return 0.0
    normal = np.array([-u[1], u[0]])
    s = np.arange(step, span, step)
    lateral = np.array([-spec.fingertip_radius, 0.0, spec.fingertip_radius])
    pts = p1[None, None, :] + s[:, None, None] * u + lateral[None, :, None] * normal
    rc = obs.grid.xy_to_rc(pts.reshape(-1, 2))
    inside = obs.grid.in_bounds(rc)
    hit = np.zeros(len(rc), dtype=bool)
    hit[inside] = obs.obstacles[rc[inside, 0], rc[inside, 1]]
    return float(hit.reshape(len(s), len(lateral)).any(axis=1).sum() * step)


def guard_push_target(obs, push: Push, spec, margin: float, roller: Roller | None = None,
                      chain: bool = False) -> Push | None:
    """The fall guard: a push-target whose predicted target centre stays ``margin`` inside the
    table edges, shortened if it must be (down to the shortest push); None if no length of
    this push keeps the target on the table. ``roller``: the target rolls on after the push
    (policies.rolling), and it is where the roll ends that must stay inside. ``chain``: the
    prediction counts the obstacles the finger shoves into the target (chain_length), and a
    push whose shortened end is still outside along an axis that shortening cannot fix (a
    target already in the margin band, pushed along the edge) is refused as well."""
    from policies.primitives import push_target

    hx, hy = 0.5 * obs.grid.size_x - margin, 0.5 * obs.grid.size_y - margin
    theta, d = push.action
    u = np.array([math.cos(theta), math.sin(theta)])
    centre = predicted_target_centre(obs, push, spec, chain)
    if roller is not None:
        centre = centre + roller.offset(u)
    if abs(centre[0]) <= hx and abs(centre[1]) <= hy:
        return push
    extra = centre - (np.asarray(obs.target_xy, float) + d * u)  # the part that does not depend on d
    d_max = d
    for axis, half in ((0, hx), (1, hy)):
        if abs(u[axis]) > 1e-9:
            start = obs.target_xy[axis] + extra[axis]
            room = (half - np.sign(u[axis]) * start) / abs(u[axis])
            d_max = min(d_max, room)
    dmin = spec.push_target_distance[0]
    if d_max < dmin:
        return None
    if chain:
        end = np.asarray(obs.target_xy, float) + extra + d_max * u
        if abs(end[0]) > hx + 1e-9 or abs(end[1]) > hy + 1e-9:
            return None
    shorter = push_target(obs, theta, float(d_max), spec)
    return shorter if isinstance(shorter, Push) else None


def resolve_with_turns(obs, name: str, action: tuple, spec, max_turns: int = 16, fall_guard: float = 0.0,
                       roller: Roller | None = None, chain: bool = False, avoid: tuple[float, float] | None = None):
    """(push, action_used, turns): the push of ``action``, or, when its geometry refuses it
    and the primitive has a theta, of the nearest theta +- k * THETA_STEP that works;
    (Invalid, action, -1) when none does. ``fall_guard`` (m, 0 = off): a push-target must also
    leave the target at least this far inside the table (guard_push_target), else it counts as
    refused and theta turns; ``roller``, for a target that rolls: where its roll ends; ``chain``:
    the guard's chain rule (guard_push_target); ``avoid`` = (theta, half width): directions that
    close to theta count as refused too (a push just blocked along it)."""
    prim = REGISTRY[name]
    names = prim.action_space(spec).names

    def usable(a):
        if avoid is not None and abs(math.remainder(a[names.index("theta")] - avoid[0], 2 * math.pi)) < avoid[1]:
            return None, None
        p = prim.push(obs, tuple(a), spec)
        if isinstance(p, Push) and (fall_guard > 0 or roller is not None) and name == "push_target":
            guarded = guard_push_target(obs, p, spec, fall_guard, roller, chain)
            return guarded if guarded is not None else None, p
        return (p if isinstance(p, Push) else None), p

    if avoid is not None and "theta" not in names:
        raise ValueError(f"resolve_with_turns: {name} has no theta to avoid")
    ok, first = usable(action)
    if ok is not None:
        return ok, tuple(float(v) for v in ok.action) if len(action) else tuple(action), 0
    if "theta" not in names:
        return first, tuple(action), -1
    i = names.index("theta")
    for k in range(1, max_turns + 1):
        for sgn in (1, -1):
            a = list(action)
            a[i] = math.remainder(action[i] + sgn * k * THETA_STEP, 2 * math.pi)
            ok, p = usable(a)
            first = first if first is not None else p
            if ok is not None:
                return ok, tuple(float(v) for v in ok.action), k
    if first is None:  # every direction tried was avoided
        first = Invalid(name, "every direction is too close to the push that was just blocked")
    return first, tuple(action), -1


def resolve_push_target(obs, theta: float, d: float, spec, max_turns: int = 16, fall_guard: float = 0.0):
    """(push, theta_used, turns) of a push-target along theta (see resolve_with_turns)."""
    push, action, turns = resolve_with_turns(obs, "push_target", (theta, d), spec, max_turns, fall_guard)
    return push, action[0], turns


def actor_input(z_t: torch.Tensor, edge_distances) -> torch.Tensor:
    """The push-target actor's input: standardised latent + 4 edge distances / 0.5."""
    e = torch.as_tensor(np.asarray(edge_distances, dtype=np.float32) / EDGE_SCALE).reshape(-1, 4)
    return torch.cat([z_t, e.to(z_t.dtype)], dim=1)


class LearnedAgent:
    """decide(obs) -> Decision. ``nets`` holds torch modules by name (an encoder plus each
    primitive's networks as ``primitives`` names them)."""

    def __init__(self, spec: FeatureSpec, nets: dict, primitives: dict[str, PrimitiveNets], name: str = "tso",
                 seed: int = 0, mask_unchanged_push_obstacle: bool = False, fall_guard: float = 0.0,
                 fallback: bool = False, roll_per_radius: float = 0.0, push_target_bonus: float = 0.0,
                 fall_guard_chain: bool = False, turn_after_blocked: bool = False):
        unknown = [p for p in primitives if p not in REGISTRY]
        if unknown or not primitives:
            raise ValueError(f"LearnedAgent: primitives must be a non-empty subset of {list(REGISTRY)}, got {list(primitives)}")
        self.spec = spec
        self.nets = {k: v.eval() for k, v in nets.items()}
        self.primitives = dict(primitives)
        self.name = name
        self.spaces = {p: REGISTRY[p].action_space(spec) for p in primitives}
        self.high_level = all(n.q is not None for n in primitives.values())
        self.mask_unchanged_push_obstacle = bool(mask_unchanged_push_obstacle)
        self.fall_guard = float(fall_guard)
        self.fall_guard_chain = bool(fall_guard_chain)
        self.fallback = bool(fallback)
        self.roll_per_radius = float(roll_per_radius)
        self.push_target_bonus = float(push_target_bonus)
        self.turn_after_blocked = bool(turn_after_blocked)
        self._last: _LastDecision | None = None
        # Wall time (ms) of the last decision's encoder call and of the rest (validity, the
        # policies and Q-networks, the push geometry), for benchmarks.
        self.last_timings: dict[str, float] = {}

    def reseed(self, seed: int) -> None:  # deterministic; a new episode forgets the last push
        self._last = None

    def _unchanged_after_push_obstacle(self, obs: Observation) -> bool:
        last = self._last
        if not self.mask_unchanged_push_obstacle or last is None or last.primitive != "push_obstacle":
            return False
        return float(np.mean(np.abs(obs.V_push_obstacle - last.V_push_obstacle))) < UNCHANGED_TOL

    def _blocked_push_target(self, obs: Observation) -> float | None:
        """theta of the last push-target if the target did not follow it (moved less than
        BLOCKED_SHARE of its length), else None."""
        last = self._last
        if not self.turn_after_blocked or last is None or last.primitive != "push_target" or not last.pushed:
            return None
        theta, d = last.action[:2]
        moved = float(np.linalg.norm(np.asarray(obs.target_xy, float) - last.target_xy))
        return float(theta) if moved < BLOCKED_SHARE * float(d) else None

    def decide(self, obs: Observation) -> Decision:
        with one_thread():
            d = self._decide(obs)
        self._last = _LastDecision(d.primitive, np.array(obs.V_push_obstacle, copy=True),
                                   np.array(obs.target_xy, float), tuple(d.action), isinstance(d.push, Push))
        return d

    @torch.no_grad()
    def latents(self, obs: Observation, names=None) -> dict[str, torch.Tensor]:
        """The standardised latent of each primitive's visual state (1 x D), one encoder
        call for all of them."""
        names = list(self.primitives if names is None else names)
        V = np.stack([REGISTRY[p].visual_state(obs) for p in names]).astype(np.float32)
        z = self.nets["encoder"](torch.from_numpy(V)[:, None])
        return {p: self.nets[self.primitives[p].latent](z[i:i + 1]) for i, p in enumerate(names)}

    def _act(self, p: str, z: torch.Tensor, edges: torch.Tensor) -> tuple[tuple, torch.Tensor]:
        """(action in the primitive's units, the unit action its Q-network sees)."""
        name = self.primitives[p].policy
        space = self.spaces[p]
        if name is None:
            return (), torch.zeros(1, 0)
        head = self.nets[name]
        out = head.policy_action(z, edges)
        if head.outputs_unit:
            return tuple(float(v) for v in space.from_unit(out[0].numpy())), out
        action = tuple(float(v) for v in out[0])
        return action, torch.tensor(space.to_unit(action)[None, :], dtype=torch.float32)

    @torch.no_grad()
    def _decide(self, obs: Observation) -> Decision:
        spec, n = self.spec, self.nets
        valid = valid_primitives(obs, spec)
        for p in valid:
            valid[p] = valid[p] and p in self.primitives  # never offer what the bundle lacks
        masked = ""
        if valid.get("push_obstacle") and self._unchanged_after_push_obstacle(obs):
            valid["push_obstacle"] = False
            masked = "; push-obstacle masked (the last one changed nothing)"
        candidates = [p for p in self.primitives if valid[p]] or [next(iter(self.primitives))]
        t0 = time.perf_counter()
        z = self.latents(obs)  # every primitive's, in one batch: the same numbers whatever is valid
        t1 = time.perf_counter()
        edges = torch.as_tensor(np.asarray(obs.edge_distances, dtype=np.float32)).reshape(1, 4)
        actions: dict[str, tuple] = {}
        units: dict[str, torch.Tensor] = {}
        for p in candidates:
            actions[p], units[p] = self._act(p, z[p], edges)
        scores: dict[str, float] = {}
        chosen = candidates[0]
        bonus_note = ""
        if self.high_level:
            for p in candidates:
                scores[p] = float(n[self.primitives[p].q](z[p], units[p])[0])
        bad = [f"{p} action {list(a)}" for p, a in actions.items() if not all(math.isfinite(v) for v in a)]
        bad += [f"{p} Q-value {q}" for p, q in scores.items() if not math.isfinite(q)]
        if bad:  # never a push (nor a choice) from numbers that are not finite
            reason = "decision not finite: " + "; ".join(bad)
            self.last_timings = {"encoder": (t1 - t0) * 1e3, "policies": (time.perf_counter() - t1) * 1e3}
            return Decision(chosen, actions[chosen], Invalid(chosen, reason), scores, valid, reason, refused=reason)
        if self.high_level:
            chosen = max(scores, key=scores.get)
            if self.push_target_bonus > 0 and chosen != "push_target" and "push_target" in scores \
                    and scores["push_target"] + self.push_target_bonus >= scores[chosen]:
                bonus_note = (f"; push-target over {chosen.replace('_', '-')} by its Q bonus "
                              f"({self.push_target_bonus:g})")
                chosen = "push_target"
        action = actions[chosen]
        roller = roll_axis(obs, self.roll_per_radius) if self.roll_per_radius > 0 and "push_target" in candidates else None
        blocked = self._blocked_push_target(obs) if chosen == "push_target" else None
        avoid = (blocked, BLOCKED_TURN) if blocked is not None else None
        push, used, turns = resolve_with_turns(obs, chosen, action, spec, fall_guard=self.fall_guard, roller=roller,
                                                 chain=self.fall_guard_chain, avoid=avoid)
        note = (f"high level: {chosen.replace('_', '-')}" if self.high_level else f"{chosen.replace('_', '-')} only") + masked + bonus_note
        if avoid is not None:
            note += f"; the last push-target (theta {math.degrees(blocked):.0f} deg) left the target where it was"
        if self.fallback and self.high_level and turns < 0 and not isinstance(push, Push):
            for alt in sorted((p for p in candidates if p != chosen), key=scores.get, reverse=True):
                a_push, a_used, a_turns = resolve_with_turns(obs, alt, actions[alt], spec, fall_guard=self.fall_guard,
                                                             roller=roller, chain=self.fall_guard_chain)
                if isinstance(a_push, Push):
                    note += (f"; {chosen.replace('_', '-')} has no usable direction, "
                             f"fell back to {alt.replace('_', '-')}")
                    chosen, action, push, used, turns = alt, actions[alt], a_push, a_used, a_turns
                    break
        if turns > 0:
            i = self.spaces[chosen].names.index("theta")
            note += f"; theta turned {math.degrees(used[i] - action[i]):+.0f} deg to a usable push"
        if roller is not None and chosen == "push_target":
            note += f"; the target rolls (radius {roller.radius * 100:.1f} cm)"
        if chosen == "push_target" and isinstance(push, Push) and used[1] < action[1] - 1e-9:
            note += f"; shortened to {used[1] * 100:.1f} cm to keep the target on the table"
        elif turns < 0 and not isinstance(push, Push):
            note += "; no valid action in any direction"
        self.last_timings = {"encoder": (t1 - t0) * 1e3, "policies": (time.perf_counter() - t1) * 1e3}
        return Decision(chosen, used, push, scores, valid, note)
