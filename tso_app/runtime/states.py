"""The app's states and the one table of transitions between them (DESIGN.md).

Each state's handler (tso_app.runtime.app.App.<state>) does its work and returns an Event; the next
state is TRANSITIONS[(state, event)]. There are no other hidden paths: a (state, event) pair
missing from the table is a bug and raises.
"""

from __future__ import annotations

import enum


class State(str, enum.Enum):
    CONNECT = "CONNECT"
    HOME = "HOME"
    OBSERVE = "OBSERVE"
    DECIDE = "DECIDE"
    PLAN = "PLAN"
    CONFIRM = "CONFIRM"
    EXECUTE = "EXECUTE"
    CHECK = "CHECK"
    DONE = "DONE"
    FAULT = "FAULT"
    SAFE_STOP = "SAFE_STOP"


class Event(str, enum.Enum):
    OK = "ok"  # the state did its job; go on
    NEXT_EPISODE = "next_episode"  # an episode ended and another one follows
    FINISHED = "finished"  # an episode ended and it was the last one
    SINGULATED = "singulated"
    FELL = "fell"
    LOST = "lost"  # target not visible
    TIMEOUT = "timeout"  # max steps
    REFUSED = "refused"  # the plan failed the IK or the safety gate
    COLLISION = "collision"  # the finger hit an object at the push start
    INVALID = "invalid"  # the agent chose a primitive that cannot change the scene: nothing moves
    ATTENTION = "attention"  # an episode outcome after which a person must look (exit 4)
    SKIP = "skip"  # the person skipped this motion (--confirm)
    QUIT = "quit"  # the person stopped the run (--confirm q, Ctrl-C)
    FAULT = "fault"  # a hardware fault


S, E = State, Event

# (state, event) -> next state. Every episode's end is decided in OBSERVE, by the one outcome
# rule (policies.outcome), from what the last step left (a refused plan, a collision at the
# push start) and what the new observation shows; it goes through DONE, which decides between
# the next episode, the end of the run, and a stop for a person to look.
TRANSITIONS: dict[tuple[State, Event], State] = {
    (S.CONNECT, E.OK): S.HOME,
    (S.HOME, E.OK): S.OBSERVE,
    (S.HOME, E.FINISHED): S.DONE,
    (S.OBSERVE, E.OK): S.DECIDE,
    (S.OBSERVE, E.SINGULATED): S.DONE,
    (S.OBSERVE, E.FELL): S.DONE,
    (S.OBSERVE, E.LOST): S.DONE,
    (S.OBSERVE, E.TIMEOUT): S.DONE,  # max steps reached and still not singulated
    (S.OBSERVE, E.REFUSED): S.DONE,  # the last plan was refused
    (S.OBSERVE, E.COLLISION): S.DONE,
    (S.DECIDE, E.OK): S.PLAN,
    (S.DECIDE, E.INVALID): S.CHECK,  # nothing to plan; the step counts
    (S.DECIDE, E.REFUSED): S.CHECK,  # the decision's numbers are not finite: refused as a plan is
    (S.PLAN, E.OK): S.CONFIRM,
    (S.PLAN, E.REFUSED): S.CHECK,
    (S.CONFIRM, E.OK): S.EXECUTE,
    (S.CONFIRM, E.SKIP): S.CHECK,
    (S.CONFIRM, E.QUIT): S.SAFE_STOP,
    (S.EXECUTE, E.OK): S.CHECK,
    (S.EXECUTE, E.REFUSED): S.CHECK,  # the controller's own safety limits refused the plan before it moved
    (S.CHECK, E.OK): S.OBSERVE,
    (S.CHECK, E.REFUSED): S.DONE,  # --dry-run: one plan per episode, never moved
    (S.DONE, E.NEXT_EPISODE): S.HOME,
    (S.DONE, E.FINISHED): S.SAFE_STOP,
    (S.DONE, E.ATTENTION): S.SAFE_STOP,  # an outcome a person must look at (exit 4)
    (S.FAULT, E.OK): S.SAFE_STOP,
}
# From every working state a hardware fault leads to FAULT, and a person's stop to SAFE_STOP.
for _s in (S.CONNECT, S.HOME, S.OBSERVE, S.DECIDE, S.PLAN, S.CONFIRM, S.EXECUTE, S.CHECK):
    TRANSITIONS[(_s, E.FAULT)] = S.FAULT
    TRANSITIONS[(_s, E.QUIT)] = S.SAFE_STOP

TERMINAL = S.SAFE_STOP


def next_state(state: State, event: Event) -> State:
    try:
        return TRANSITIONS[(state, event)]
    except KeyError:
        allowed = sorted(e.value for (s, e) in TRANSITIONS if s == state)
        raise RuntimeError(f"no transition from {state.value} on {event.value}; allowed: {', '.join(allowed)}") from None
