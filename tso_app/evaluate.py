"""Headless evaluation on the twin: N seeded episodes, the Table-I row, optionally in parallel.

Episode k of seed S is always scene seed S + k (and the agent is reseeded with it), so rows of
different policies compare like for like and a split over workers gives the same episodes.
Backends: "local" (this process, or a pool of spawned processes) and "ray"
(``tso_app.ray_backend``: a Ray cluster or a local Ray), which give the same episodes.
Ctrl-C, SIGTERM and SIGHUP end an evaluation (``Interrupted``): the episode under way stops
safely, the local pool's workers are ended, and the CLI exits 130 / 143 / 129.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from dataclasses import dataclass

from tso_app.app import App, RunOptions, summarize
from tso_app.errors import Interrupted
from tso_app.stopping import hold_signals, ignore_stop_signals_in_children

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


def _setup(job: EvalJob):
    from tso_app.agent_setup import make_agent
    from tso_app.session import build_session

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
    _WORKER["session"], _WORKER["agent"], _ = _setup(job)


def _work(k: int) -> dict:
    return run_episode(_WORKER["session"], _WORKER["agent"], _WORKER["job"], k)


BACKENDS = ("local", "ray")


def evaluate(job: EvalJob, episodes: int, workers: int | None = 1, on_episode=None,
             backend: str = "local", warn=None) -> tuple[list[dict], str, float]:
    """(per-episode entries sorted by episode, agent description, wall seconds).

    ``workers``: local processes (1: this process), or Ray actors (None: the cluster's CPUs)."""
    t0 = time.perf_counter()
    entries: list[dict] = []
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    if backend == "ray":
        from tso_app.ray_backend import require_ray, run_episodes

        require_ray()
        desc = _agent_description(job)  # bad input fails here, before Ray starts
        cb = (lambda _j, e: on_episode(e)) if on_episode else None
        entries = run_episodes([_portable(job)], [range(episodes)], workers=workers, on_episode=cb, warn=warn)[0]
        return entries, desc, time.perf_counter() - t0
    workers = workers or 1
    if workers <= 1:
        import torch

        # One torch thread, as in every worker: a learned agent's float sums depend on the
        # thread count, and a contact can turn on the last bit; the same for every split.
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            session, agent, desc = _setup(job)
            for k in range(episodes):
                e = run_episode(session, agent, job, k)
                entries.append(e)
                if on_episode:
                    on_episode(e)
            session.close()
        finally:
            torch.set_num_threads(threads)
    else:
        desc = _agent_description(job)  # bad input fails here, before any worker starts
        ctx = mp.get_context("spawn")
        # The workers ignore Ctrl-C and SIGHUP (a terminal sends them to the whole process
        # group): this process stops, then ends them, so none prints a traceback of its own.
        with ignore_stop_signals_in_children():
            pool = ctx.Pool(workers, initializer=_init_worker, initargs=(job,))
        try:
            for e in pool.imap_unordered(_work, range(episodes)):
                entries.append(e)
                if on_episode:
                    on_episode(e)
            pool.close()
        finally:
            with hold_signals(what="ending the worker processes", raise_after=True):
                pool.terminate()  # done, or stopped: every worker ends (SIGTERM), none is left behind
                pool.join()
    entries.sort(key=lambda e: e["episode"])
    return entries, desc, time.perf_counter() - t0


def _portable(job: EvalJob) -> EvalJob:
    """The job with its files as absolute paths: a Ray worker need not share our folder."""
    import dataclasses
    from pathlib import Path

    return dataclasses.replace(job, policy=str(Path(job.policy).resolve()) if job.policy else None,
                               calibration=str(Path(job.calibration).resolve()) if job.calibration else None)


def _agent_description(job: EvalJob) -> str:
    """Builds the agent once in this process: checks the choice and names it."""
    from tso_app.agent_setup import make_agent
    from tso_app.cell import feature_spec

    return make_agent(job.cfg, feature_spec(job.cfg), job.policy, job.baseline, job.seed, job.protocol)[1]


def row(entries: list[dict], env: str, policy: str, protocol: str = "tso") -> dict:
    return {"env": env, "policy": policy, "protocol": protocol} | summarize(entries)
