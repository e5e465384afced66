"""``tso-app sweep``: where the agent breaks, one randomised factor at a time (tso_app.evaluation.sweep).

Every point of each factor's grid is N episodes on the same seeds (fingertip mode, or the UR5e
twin with --mode arm), on the neutral profile with that factor alone fixed; ``--out DIR`` (new
or empty) gets ``sweep.json`` (per point: episodes, successes, success rate with its 95 % Wilson
interval, mean actions, outcomes; the factor's [randomize_eval] range) and ``sweep.png``
(success against each factor).
sweep.json is rewritten after every point, so a long sweep can be looked at as it runs;
``episodes/NAME.jsonl`` holds each evaluation's episodes (``plain``, ``FACTOR=VALUE``, or a
leave-one-out run's name), one line each, as ``eval --out`` writes them.

``--leave-one-out``: instead, the Real-proxy profile ([randomize_eval]) with one group of
factors at a time back at the plain twin's values (``--runs``: plain, all, physics, shapes,
sensing, calibration), the same seeds in every run; sweep.png is a bar a run.
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from tso_app.commands import positive, seed
from tso_app.errors import BadInput
from tso_app.runtime.record import dumps

if TYPE_CHECKING:
    from tso_app.config import AppConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from tso_app.evaluation.sweep import FACTOR_NAMES, LEAVE_OUT_RUNS

    parser.add_argument("--out", metavar="DIR", required=True, help="sweep.json and sweep.png go here (new or empty)")
    parser.add_argument("--factors", default=None, metavar="A,B",
                        help=f"factors to sweep (default all: {', '.join(FACTOR_NAMES)})")
    parser.add_argument("--leave-one-out", action="store_true",
                        help="leave one group of factors out of --randomize eval at a time, instead of one factor alone")
    parser.add_argument("--runs", default=None, metavar="A,B",
                        help=f"with --leave-one-out: which runs (default all: {', '.join(LEAVE_OUT_RUNS)})")
    parser.add_argument("--episodes", type=positive, default=40, help="episodes per point (default 40)")
    parser.add_argument("--seed", type=seed, default=0, help="episode k of every point uses scene seed SEED + k")
    parser.add_argument("--env", choices=("env1", "env2", "env3"), default=None, help="scenes (default: [episode] env)")
    parser.add_argument("--mode", choices=("fingertip", "arm"), default="fingertip",
                        help="twin mode (default fingertip; arm: the UR5e twin, its wrist camera and the planner)")
    parser.add_argument("--policy", metavar="DIR", default=None, help="policy bundle (default: [policy] dir)")
    parser.add_argument("--workers", type=positive, default=1, help="local worker processes (default 1)")
    parser.add_argument("--json", action="store_true", help="end stdout with the sweep as one JSON line")


def _given(names: str | None, default) -> str:
    """The list a flag named (an empty one stays empty and is refused), or all when it is left out."""
    return ",".join(default) if names is None else names


def run(args: argparse.Namespace, cfg: AppConfig) -> int:
    from tso_app.commands.eval import available_cores, episode_line
    from tso_app.runtime.record import atomic_write, claim_out_dir, dumps
    from tso_app.evaluation.sweep import (FACTOR_NAMES, LEAVE_OUT_RUNS, plot_leave_one_out, plot_sweep, run_leave_one_out,
                               run_sweep)

    if args.leave_one_out:
        if args.factors is not None:
            raise BadInput("--factors sweeps one factor at a time; with --leave-one-out give --runs", field="--factors")
        names, known, field = _given(args.runs, LEAVE_OUT_RUNS), LEAVE_OUT_RUNS, "--runs"
    else:
        if args.runs is not None:
            raise BadInput("--runs goes with --leave-one-out", field="--runs")
        names, known, field = _given(args.factors, FACTOR_NAMES), FACTOR_NAMES, "--factors"
    factors = [f.strip() for f in names.split(",") if f.strip()]
    unknown = [f for f in factors if f not in known]
    if unknown or not factors or len(set(factors)) != len(factors):
        what = "twice" if factors and not unknown else repr(unknown[0] if unknown else "(none)")
        raise BadInput(f"{field}: {what}; choose from {', '.join(known)}", field=field)
    cores = available_cores()
    workers = min(args.workers, cores, args.episodes)
    out_dir = claim_out_dir(args.out)
    out = sys.stderr if args.json else sys.stdout

    def save(result) -> None:
        atomic_write(out_dir / "sweep.json", dumps(result, indent=1).encode())

    def save_episodes(name: str, entries: list[dict]) -> None:  # for paired, episode-by-episode comparisons
        (out_dir / "episodes").mkdir(exist_ok=True)
        atomic_write(out_dir / "episodes" / f"{name}.jsonl", "".join(dumps(episode_line(e)) + "\n" for e in entries).encode())

    common = dict(policy=args.policy, env=args.env or cfg.episode.env, episodes=args.episodes, seed=args.seed,
                  workers=workers, mode=args.mode, log=lambda m: print(m, file=out, flush=True), on_point=save,
                  on_run=save_episodes)
    if args.leave_one_out:
        result = run_leave_one_out(cfg, runs=factors, **common)
    else:
        result = run_sweep(cfg, factors=factors, **common)
    save(result)
    (plot_leave_one_out if args.leave_one_out else plot_sweep)(result, out_dir / "sweep.png")
    print(f"tso-app sweep: {out_dir / 'sweep.json'}, {out_dir / 'sweep.png'}", file=out)
    if args.json:
        print(dumps(result))
    return 0
