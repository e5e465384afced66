"""Headless evaluation on the twin: N seeded episodes, the Table-I row, optionally in parallel.

Episode k of seed S is always scene seed S + k (and the agent is reseeded with it), so rows of
different policies compare like for like and a split over workers gives the same episodes.
Backends: "local" (this process, or a pool of spawned processes) and "ray"
(``tso_app.evaluation.ray_episodes``: a Ray cluster or a local Ray), which give the same episodes.
Ctrl-C, SIGTERM and SIGHUP end an evaluation (``Interrupted``): the episode under way stops
safely, the local pool's workers are ended, and the CLI exits 130 / 143 / 129.
"""

from __future__ import annotations

import multiprocessing as mp
import time

from tso_app.evaluation.episodes import EvalJob, _init_worker, _work, run_episode, setup_episode
from tso_app.runtime.app import summarize
from tso_app.runtime.stopping import hold_signals, ignore_stop_signals_in_children

__all__ = ["BACKENDS", "EvalJob", "evaluate", "row", "run_episode"]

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
        from tso_app.evaluation.ray_backend import require_ray
        from tso_app.evaluation.ray_episodes import run_episodes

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
            session, agent, desc = setup_episode(job)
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
    from tso_app.cell.agents import make_agent
    from tso_app.cell import feature_spec

    return make_agent(job.cfg, feature_spec(job.cfg), job.policy, job.baseline, job.seed, job.protocol)[1]


def row(entries: list[dict], env: str, policy: str, protocol: str = "tso") -> dict:
    return {"env": env, "policy": policy, "protocol": protocol} | summarize(entries)
