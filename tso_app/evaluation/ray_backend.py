"""Scale-out on Ray: seeded units of work (evaluation episodes, data shards) on a Ray cluster
or on a local Ray started here.

Ray is optional (``pip install tso-app[ray]``); without it ``require_ray`` is one line, exit 2.
Where Ray runs: ``RAY_ADDRESS`` when it is set (a cluster's head, ``ray://HOST:10001`` or
``HOST:6379``), else a Ray started in this process with ``workers`` CPUs and shut down after.
A Ray that the caller has already initialised is used as it is and left running.

Every unit is seeded by itself (episode k of seed S is scene S + k, the agent reseeded with it;
shard s draws from ``default_rng([seed, s])``), so which worker runs it, and in which order,
changes nothing in its result: Ray gives the same per-episode results as the local process pool.

- ``tso_app.evaluation.ray_episodes.run_episodes`` (``eval --backend ray``, ``table``) runs
  evaluation episodes on actors over this plumbing.
- ``map_tasks`` runs a picklable ``fn(item)`` per item as Ray tasks (the data stage's shards).

Retries: a twin episode or shard is deterministic, so a unit lost with its worker is run again
(``max_restarts`` / ``max_retries``); an exception inside a unit (a bug) is not retried and is
raised here. Nothing here may drive a real robot: the jobs are twin jobs only.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from tso_app.errors import BadInput

INSTALL_HINT = "pip install 'tso-app[ray]'"
RETRIES = 2  # a unit whose worker died is run again this often (deterministic: same result)
# The driver's choices a worker must see before it imports mujoco (remote nodes do not inherit
# the driver's environment; a local Ray's workers would).
FORWARDED_ENV = ("MUJOCO_GL", "PYOPENGL_PLATFORM")


def require_ray(field: str = "--backend ray"):
    """The ``ray`` module, or BadInput (exit 2) naming the install command."""
    try:
        import ray
    except ImportError:
        raise BadInput(f"ray is not installed; {INSTALL_HINT}", field=field) from None
    return ray


@contextlib.contextmanager
def ray_session(workers: int | None = None, *, field: str = "--backend ray") -> Iterator[int]:
    """Ray for the duration of the block; yields the CPUs it has.

    Already initialised by the caller: used, left running. ``RAY_ADDRESS`` set: connect to
    that cluster (disconnect after). Else: start a local Ray with ``workers`` CPUs (default
    this machine's) and shut it down after."""
    ray = require_ray(field)
    started = False
    if not ray.is_initialized():
        env = {k: os.environ[k] for k in FORWARDED_ENV if k in os.environ}
        kw: dict[str, Any] = {"include_dashboard": False, "logging_level": "WARNING",
                              "runtime_env": {"env_vars": env} if env else None}
        address = os.environ.get("RAY_ADDRESS") or None
        if address is None:  # "local": a new Ray, never another one found on this machine
            kw["num_cpus"] = workers or os.cpu_count() or 1
        kw["address"] = address or "local"
        try:
            ray.init(**kw)
        except ConnectionError as e:
            raise BadInput(f"cannot reach the Ray cluster: {' '.join(str(e).split())}",
                           field=f"RAY_ADDRESS={address}") from None
        started = True
    try:
        yield max(1, int(ray.cluster_resources().get("CPU", 1)))
    finally:
        if started:
            ray.shutdown()


def plan_workers(requested: int | None, cpus: int, units: int, warn: Callable[[str], None] | None = None) -> int:
    """How many actors or tasks in flight: as requested (default: the cluster's CPUs), never
    more than the cluster's CPUs (an actor holds its CPU for its life: more would wait for
    ever) nor than the units."""
    n = requested or cpus
    if n > cpus and warn is not None:
        warn(f"--workers {n} capped at the Ray cluster's {cpus} CPUs")
    return max(1, min(n, cpus, units))


def map_tasks(fn: Callable[[Any], Any], items: Sequence, *, workers: int | None = None,
              warn: Callable[[str], None] | None = None) -> Iterator[tuple[Any, Any]]:
    """(item, fn(item)) for every item, as the Ray tasks finish; at most ``workers`` in flight
    (default: the cluster's CPUs). ``fn`` must be picklable (a module-level function or a
    frozen dataclass with ``__call__``); each task has one CPU."""
    items = list(items)
    if not items:
        return
    with ray_session(workers) as cpus:
        ray = require_ray()
        n = plan_workers(workers, cpus, len(items), warn)
        task = ray.remote(num_cpus=1, max_retries=RETRIES)(_call)
        fn_ref = ray.put(fn)
        pending: dict = {}
        todo = iter(items)
        for item in todo:
            pending[task.remote(fn_ref, item)] = item
            if len(pending) >= n:
                break
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            ref = done[0]
            item = pending.pop(ref)
            result = ray.get(ref)
            nxt = next(todo, _END)
            if nxt is not _END:
                pending[task.remote(fn_ref, nxt)] = nxt
            yield item, result


_END = object()


def _call(fn, item):
    import torch

    torch.set_num_threads(1)
    return fn(item)


def warn_stderr(text: str) -> None:
    print(f"tso-app: {text}", file=sys.stderr, flush=True)
