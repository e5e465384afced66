"""Evaluation episodes on Ray: ``run_episodes`` runs any number of ``EvalJob``s, each with its
episode indices, on a pool of actors that each build a job's session and agent once (as the
local pool's workers do) and reuse them. Over the generic plumbing of ``ray_backend``."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

from tso_app.evaluation.episodes import run_episode, setup_episode
from tso_app.evaluation.ray_backend import RETRIES, plan_workers, ray_session, require_ray


class EpisodeRunner:
    """A Ray actor: runs episodes of the jobs it was given, building each job's session and
    agent on its first episode and keeping them (one torch thread, as the local pool's
    workers)."""

    def __init__(self, jobs: Sequence) -> None:
        import torch

        torch.set_num_threads(1)
        self.jobs = list(jobs)
        self.built: dict[int, tuple] = {}

    def run(self, j: int, k: int) -> tuple[int, dict]:
        if j not in self.built:
            session, agent, _ = setup_episode(self.jobs[j])
            self.built[j] = (session, agent)
        session, agent = self.built[j]
        return j, run_episode(session, agent, self.jobs[j], k)


def run_episodes(jobs: Sequence, indices: Sequence[Iterable[int]], *, workers: int | None = None,
                 on_episode: Callable[[int, dict], None] | None = None,
                 warn: Callable[[str], None] | None = None) -> list[list[dict]]:
    """Episodes ``indices[j]`` of each ``tso_app.evaluation.evaluate.EvalJob`` ``jobs[j]`` on Ray.

    Returns, per job, its entries sorted by episode; ``on_episode(j, entry)`` is called as each
    episode finishes (in completion order). ``workers``: actors (default: the cluster's CPUs).
    Inside ``ray_session`` when the caller has none."""
    units = [(j, int(k)) for j, ks in enumerate(indices) for k in ks]
    out: list[list[dict]] = [[] for _ in jobs]
    if not units:
        return out
    with ray_session(workers) as cpus:
        ray = require_ray()
        from ray.util import ActorPool

        n = plan_workers(workers, cpus, len(units), warn)
        # The jobs go by value (a config each, a few kB): an actor restarted after its
        # worker died needs its constructor arguments, which a ref might no longer hold.
        actor = ray.remote(num_cpus=1, max_restarts=RETRIES, max_task_retries=RETRIES)(EpisodeRunner)
        actors = [actor.remote(list(jobs)) for _ in range(n)]
        try:
            pool = ActorPool(actors)
            for j, entry in pool.map_unordered(lambda a, u: a.run.remote(*u), units):
                out[j].append(entry)
                if on_episode is not None:
                    on_episode(j, entry)
        finally:
            for a in actors:
                ray.kill(a)
    for entries in out:
        entries.sort(key=lambda e: e["episode"])
    return out
