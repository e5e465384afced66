"""The training package's own evaluation loop (used when ``tso-app eval`` is not available).

Episode k runs on scene seed ``seed0 + k``. Success: ground-truth singulated within max_steps
(15). Failure: the target fell off the table, a finger collision at a push start, the target
no longer visible, or max_steps without success. Mean / std of actions are over successful
episodes (as in the paper's Table I).
"""

from __future__ import annotations

import time

import numpy as np

from policies.mask import TargetNotVisible


def evaluate(env, agent, episodes: int, seed0: int = 0, log=print, log_every: int = 50) -> dict:
    t0 = time.time()
    outcomes = {"singulated": 0, "fell": 0, "collision": 0, "hidden": 0, "timeout": 0, "skipped": 0}
    actions, primitives = [], {}
    for k in range(episodes):
        if hasattr(agent, "reseed"):
            agent.reseed(seed0 + k)
        try:
            obs, _ = env.reset(seed0 + k)
        except TargetNotVisible:
            outcomes["skipped"] += 1
            continue
        steps = 0
        while True:
            dec = agent.decide(obs)
            primitives[dec.primitive] = primitives.get(dec.primitive, 0) + 1
            r = env.step(dec.push)
            steps += 1
            if r.done:
                break
            obs = r.obs
        if r.info["singulated"]:
            outcomes["singulated"] += 1
            actions.append(steps)
        elif r.info["fell"]:
            outcomes["fell"] += 1
        elif r.info["collision"]:
            outcomes["collision"] += 1
        elif r.info.get("hidden"):
            outcomes["hidden"] += 1
        else:
            outcomes["timeout"] += 1
        if log is not None and ((k + 1) % log_every == 0 or k + 1 == episodes):
            n = k + 1 - outcomes["skipped"]
            log(f"eval {getattr(agent, 'name', '?')} {k + 1}/{episodes}: success {outcomes['singulated'] / max(n, 1):.3f}, "
                f"{time.time() - t0:.0f} s")
    n = episodes - outcomes["skipped"]
    return {
        "episodes": n,
        "seed0": seed0,
        "success_rate": outcomes["singulated"] / max(n, 1),
        "mean_actions": float(np.mean(actions)) if actions else None,
        "std_actions": float(np.std(actions)) if actions else None,
        "outcomes": outcomes,
        "primitives": primitives,
        "max_steps": env.max_steps,
        "seconds": round(time.time() - t0, 1),
    }
