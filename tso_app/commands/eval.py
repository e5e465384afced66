"""``tso-app eval``: N seeded episodes on the twin, headless; prints the Table-I row.

Fingertip mode (the paper's floating finger) by default; --mode arm runs the UR5e twin with
the rendered wrist camera, the full motion planner and the safety gate. Success is the twin's
ground truth (singulated within max_steps), as in the paper's simulations.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import TYPE_CHECKING

from tso_app.commands import positive
from tso_app.commands.run import add_common
from tso_app.errors import BadInput
from tso_app.runtime.record import dumps

if TYPE_CHECKING:
    from tso_app.config import AppConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_common(parser)
    parser.add_argument("--mode", choices=("fingertip", "arm"), default="fingertip", help="twin mode (default fingertip)")
    parser.add_argument("--protocol", choices=("tso", "paper-random"), default="tso",
                        help="the rules (tso: the paper's TSO rows; paper-random: its Random row's harsher ones)")
    parser.add_argument("--backend", choices=("local", "ray"), default="local",
                        help="local: processes on this machine (default); ray: a Ray cluster at RAY_ADDRESS, "
                        "else a local Ray (pip install 'tso-app[ray]')")
    parser.add_argument("--workers", type=positive, default=None,
                        help="parallel workers (local: processes, default and most this machine's cores; "
                        "ray: actors, default the cluster's CPUs)")
    parser.add_argument("--out", metavar="DIR", default=None,
                        help="also write episodes.jsonl (one line per episode) and row.json into DIR (must be new or empty)")


def run(args: argparse.Namespace, cfg: AppConfig) -> int:
    from tso_app.cell.agents import agent_options_set
    from tso_app.runtime.console import Progress, table
    from tso_app.evaluation.evaluate import EvalJob, evaluate, row
    from tso_app.runtime.record import claim_out_dir, dumps

    env = args.env or cfg.episode.env
    episodes = args.episodes or 100
    if args.backend == "ray":
        from tso_app.evaluation.ray_backend import require_ray

        require_ray()  # one line, exit 2, before anything is written
        workers = min(args.workers, episodes) if args.workers else None
    else:
        cores = available_cores()
        if args.workers and args.workers > cores:
            print(f"tso-app eval: --workers {args.workers} capped at this machine's {cores} cores", file=sys.stderr)
        workers = min(args.workers or cores, cores, episodes)
    out_dir = claim_out_dir(args.out) if args.out else None
    if args.calibration and args.mode != "arm":
        raise BadInput("fingertip mode has no camera to calibrate; use it with --mode arm", field="--calibration")
    job = EvalJob(cfg, env, args.seed, args.mode, args.policy, args.baseline, cfg.episode.max_steps, args.calibration,
                  args.protocol, args.randomize)
    progress = Progress(episodes, enabled=True)

    def on_episode(e):
        progress.update(e["outcome"] == "singulated")
        if out_dir is not None:
            with open(out_dir / "episodes.jsonl", "a") as f:
                f.write(dumps(episode_line(e)) + "\n")

    def warn(text):
        print(f"tso-app eval: {text}", file=sys.stderr)

    entries, desc, wall = evaluate(job, episodes, workers, on_episode, backend=args.backend, warn=warn)
    policy = desc.split(" (")[0]
    options = agent_options_set(cfg, args.baseline)
    r = row(entries, env, policy, args.protocol) | ({"agent_options": options} if options else {})
    out = sys.stderr if args.json else sys.stdout
    table([r], stream=out)
    on = f"with {workers} worker(s)" if args.backend == "local" else (f"on Ray ({workers} actors)" if workers else "on Ray (an actor per CPU)")
    print(f"tso-app eval: {episodes} episodes in {wall:.0f} s {on} "
          f"({wall / episodes:.2f} s per episode, {args.mode} mode)", file=out)
    if options:
        print(f"tso-app eval: agent options over the bundle's: {', '.join(f'{k}={v}' for k, v in options.items())}",
              file=out)
    if out_dir is not None:
        (out_dir / "row.json").write_text(dumps(r | {"wall_s": wall, "workers": workers, "backend": args.backend,
                                                          "mode": args.mode, "randomize": args.randomize},
                                                     indent=2))
        print(f"tso-app eval: episodes in {out_dir / 'episodes.jsonl'}", file=out)
    if args.json:
        keys = ("env", "policy", "protocol", "episodes", "success_rate", "mean_actions", "std_actions", "outcomes")
        keys += ("agent_options",) if options else ()
        extra = {} if args.randomize == "none" else {"randomize": args.randomize, "mode": args.mode,
                                                      "seconds_per_episode": wall / episodes}
        print(dumps({k: r[k] for k in keys} | extra))
    return 0


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity, else the machine's)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def episode_line(e: dict) -> dict:
    """One line of episodes.jsonl (eval --out, sweep's episodes/): what re-runs and compares an episode."""
    line = {"episode": e["episode"], "scene_seed": e["seed"], "actions": e["actions"], "outcome": e["outcome"],
            "final_nearest_obstacle_distance": e.get("ground_truth_nearest_obstacle"), "reason": e.get("reason", "")}
    if "randomization" in e:  # a randomised twin's draws: the episode re-runs from its seed
        line["randomization"] = e["randomization"]
    return line
