"""The training package's own evaluation loop, on the training environment.

Episode k runs on scene seed ``seed0 + k``. It ends by the one outcome rule
(``policies.outcome``, judged by ground truth) that ``tso-app eval`` uses too, so both give the
same outcome for the same agent and seed. A scene whose target is hidden from the start
counts as "lost" (tso-app eval sees the same). Mean / std of actions are over successful
episodes (as in the paper's Table I).
"""

from __future__ import annotations

import time

import numpy as np

from policies.mask import TargetNotVisible
from policies.outcome import OUTCOMES


def evaluate(env, agent, episodes: int, seed0: int = 0, log=print, log_every: int = 50) -> dict:
    t0 = time.time()
    outcomes = {k: 0 for k in OUTCOMES}
    actions, primitives, per_episode = [], {}, []
    for k in range(episodes):
        seed = seed0 + k
        if hasattr(agent, "reseed"):
            agent.reseed(seed)
        steps, outcome = 0, "lost"
        try:
            obs, _ = env.reset(seed)
        except TargetNotVisible:
            obs = None
        while obs is not None:
            dec = agent.decide(obs)
            primitives[dec.primitive] = primitives.get(dec.primitive, 0) + 1
            steps += 1
            if dec.refusal():  # not finite: refused before anything moves, as tso-app eval does
                outcome = "refused"
                break
            r = env.step(dec.push)
            if r.done:
                outcome = r.info["outcome"]
                break
            obs = r.obs
        outcomes[outcome] += 1
        per_episode.append({"episode": k, "seed": seed, "outcome": outcome, "actions": steps})
        if outcome == "singulated":
            actions.append(steps)
        if log is not None and ((k + 1) % log_every == 0 or k + 1 == episodes):
            log(f"eval {getattr(agent, 'name', '?')} {k + 1}/{episodes}: success {outcomes['singulated'] / (k + 1):.3f}, "
                f"{time.time() - t0:.0f} s")
    return {
        "episodes": episodes,
        "seed0": seed0,
        "success_rate": outcomes["singulated"] / max(episodes, 1),
        "mean_actions": float(np.mean(actions)) if actions else None,
        "std_actions": float(np.std(actions)) if actions else None,
        "outcomes": outcomes,
        "primitives": primitives,
        "max_steps": env.max_steps,
        "seconds": round(time.time() - t0, 1),
        "per_episode": per_episode,
    }
