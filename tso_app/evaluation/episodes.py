"""Evaluation episodes and their workers: an ``EvalJob`` (a config, an env, a seed, a policy or
a baseline, the protocol, the twin's randomisation), the session and agent it builds, one
episode of it run by the App (episode k of seed S is scene S + k), and the local process
pool's worker functions. ``evaluate`` and the Ray episode actors (``ray_episodes``) both run
episodes through here, so the two backends give the same episodes."""

from __future__ import annotations

from dataclasses import dataclass

from tso_app.errors import Interrupted
from tso_app.runtime.app import App, RunOptions

_WORKER: dict = {}


@dataclass(frozen=True)
class EvalJob:
    cfg: object
    env: str
    seed: int
    mode: str
    policy: str | None
    baseline: str | None
    max_steps: int
    calibration: str | None = None  # arm mode: the calibration file to perceive and plan with
    protocol: str = "tso"  # the evaluation rules (policies.outcome.PROTOCOLS)
    randomize: object = "none"  # the twin's randomisation: a profile's name or ranges (tso_app.cell.randomization)


def setup_episode(job: EvalJob):
    """The job's session and agent, built once per worker: (session, agent, description)."""
    from tso_app.cell.agents import make_agent
    from tso_app.cell.session import build_session

    session = build_session(job.cfg, fake=True, mode=job.mode, env=job.env, calibration=job.calibration,
                            randomize=job.randomize)
    agent, desc = make_agent(job.cfg, session.spec, job.policy, job.baseline, job.seed, job.protocol)
    return session, agent, desc


def _options(job: EvalJob, k: int) -> RunOptions:
    return RunOptions(episodes=1, seed=job.seed, env=job.env, max_steps=job.max_steps, success="ground_truth",
                      attention_outcomes=(), verbose=False, indices=(k,), protocol=job.protocol)


def run_episode(session, agent, job: EvalJob, k: int) -> dict:
    app = App(session, agent, _options(job, k))
    result = app.run()
    if result.interrupted:  # Ctrl-C, SIGTERM, SIGHUP: the App stopped safely; the evaluation ends
        raise Interrupted(result.exit_code - 128)
    entry = dict(result.episodes[0]) if result.episodes else {"episode": k, "seed": job.seed + k, "actions": 0,
                                                               "outcome": "fault", "reason": result.fault}
    if result.fault and entry.get("outcome") == "fault":
        entry["reason"] = result.fault
    return entry


def _init_worker(job: EvalJob) -> None:
    import torch

    torch.set_num_threads(1)
    _WORKER["job"] = job
    _WORKER["session"], _WORKER["agent"], _ = setup_episode(job)


def _work(k: int) -> dict:
    return run_episode(_WORKER["session"], _WORKER["agent"], _WORKER["job"], k)
