"""The one rule that ends a singulation episode, shared by the app's state machine, the
training environment and the Gymnasium env, so that ``tso-app eval`` and ``tso-app train
evaluate`` agree on the same bundle.

After every action (and before the first) the caller gathers the ``StepFacts`` it has, and
``episode_outcome`` says whether the episode ended and how. In order:

- ``collision``: the finger hit something where the push starts (the paper's failure);
- ``refused``: the push could not be planned (workspace box, IK, safety gate). On the real
  cell a person must look; in evaluation it is a failure;
- ``fell``: the target left the table (ground truth, when there is one);
- ``lost``: the target is no longer seen (covered, flipped, out of view);
- ``fell``: the target's centre is seen off the table;
- ``singulated``: by ground truth or by the images, as the caller's rule says (the paper's
  simulations judge by ground truth; the real cell can only judge by the images);
- ``timeout``: ``max_steps`` actions taken and still not singulated (the last action is judged
  by the observation after it).

An invalid primitive (the agent chose something that cannot change the scene) is an action
that moves nothing: it counts toward ``max_steps`` and the episode goes on.

Evaluation protocols (``PROTOCOLS``) name the rules a Table-I row was measured under: ``tso``
(the rules of the paper's TSO rows, above) and ``paper-random`` (the harsher rules the paper's
Random row was measured under, from the authors' code of that time: an empty push, every
object moved less than 1 mm, ends the episode as a failure; and the random agent picks
push-target or push-obstacle 50/50 whatever their validity, an invalid push-obstacle still
running; see policies.agents.random_agent.PaperRandomAgent).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

# The outcomes this rule gives, failures after the first.
OUTCOMES = ("singulated", "fell", "lost", "collision", "refused", "empty", "timeout")
SUCCESS_RULES = ("ground_truth", "visual")
EMPTY_PUSH_M = 0.001  # paper-random: a push that moved no object this far is a failure


@dataclass(frozen=True)
class Protocol:
    """The rules of one kind of Table-I row."""

    name: str
    empty_push_fails: bool
    random_agent: str  # "valid" (a random valid primitive) or "paper" (50/50, validity ignored)
    description: str


PROTOCOLS: dict[str, Protocol] = {p.name: p for p in (
    Protocol("tso", False, "valid", "the paper's TSO rows: 15 actions; failure = the target fell, a collision "
             "at the push start, the target lost, a refused plan, or 15 actions; invalid primitives move nothing"),
    Protocol("paper-random", True, "paper", "the paper's Random row: as tso, and an empty push (every object "
             "moved < 1 mm) ends the episode as a failure; the random agent picks push-target or push-obstacle "
             "50/50 whatever their validity, an invalid push-obstacle still runs (10 cm)"),
)}


def protocol(name: str) -> Protocol:
    try:
        return PROTOCOLS[name]
    except KeyError:
        raise ValueError(f"unknown protocol {name!r}; choose one of {', '.join(PROTOCOLS)}") from None


@dataclass(frozen=True, kw_only=True)
class StepFacts:
    """What is known after an action (or at the episode's start, with actions = 0)."""

    actions: int  # actions taken so far (invalid ones included)
    max_steps: int
    start_collision: bool = False  # the last push hit something at its start
    refused: str = ""  # why the last push was refused ("" if it was not)
    target_visible: bool = True  # the target was found in the new observation
    target_on_table: bool | None = None  # its centre seen on the table (None: not observed)
    fell: bool | None = None  # ground truth: the target left the table (None: no ground truth)
    singulated_visual: bool | None = None  # by the images (None: not observed)
    singulated_ground_truth: bool | None = None  # by the simulator (None: no ground truth)
    moved: float | None = None  # how far the object that moved most moved in the last push, m
    #                             (None: no ground truth, or no push yet)


class Outcome(NamedTuple):
    outcome: str  # one of OUTCOMES
    reason: str


def episode_outcome(f: StepFacts, success: str = "ground_truth", rules: str = "tso") -> Outcome | None:
    """How the episode ended, or None while it goes on. ``success``: "ground_truth" (judge
    singulation by the simulator when it can, else by the images) or "visual" (always by the
    images, as on the real cell). ``rules``: the protocol (PROTOCOLS)."""
    if success not in SUCCESS_RULES:
        raise ValueError(f"success rule {success!r}; choose one of {', '.join(SUCCESS_RULES)}")
    p = protocol(rules)
    if f.start_collision:
        return Outcome("collision", "the finger hit an object at the push start")
    if f.refused:
        return Outcome("refused", f.refused)
    if f.fell:
        return Outcome("fell", "target off the table (ground truth)")
    if not f.target_visible:
        return Outcome("lost", "target not visible")
    if f.target_on_table is False:
        return Outcome("fell", "target seen off the table")
    if p.empty_push_fails and f.moved is not None and f.moved < EMPTY_PUSH_M:
        return Outcome("empty", f"the push moved nothing ({f.moved * 1000:.2f} mm at most; {p.name} rules)")
    by_truth = success == "ground_truth" and f.singulated_ground_truth is not None
    singulated = f.singulated_ground_truth if by_truth else f.singulated_visual
    if singulated:
        return Outcome("singulated", "ground truth" if by_truth else "visual")
    if f.actions >= f.max_steps:
        return Outcome("timeout", f"not singulated after {f.actions} actions")
    return None
