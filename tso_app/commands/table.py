"""``tso-app table``: every row of Table I the twin can reach, on the same seeds, with the
paper's figures beside each row and the gap (tso_app.evaluation.table.ROWS; fingertip mode, success by
ground truth within [episode] max_steps, as the paper's simulations), and the Real-proxy rows
beside the paper's real-robot row: arm mode under ``--randomize eval`` ("TSO/real-proxy", slow:
``--rows TSO/real-proxy`` runs it alone) and the same seeds in fingertip mode
("TSO/proxy-finger"). ``--randomize`` applies to every other row (default none: the plain
twin's Table I).

``--json`` ends stdout with ``{"rows": [{"policy", "env", "protocol", "episodes",
"success_rate", "mean_actions", "std_actions", "outcomes", "paper": {...}, ...}]}``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from tso_app.commands import positive, seed
from tso_app.runtime.record import dumps

if TYPE_CHECKING:
    from tso_app.config import AppConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=positive, default=200, help="episodes per row (default 200)")
    parser.add_argument("--seed", type=seed, default=0, help="episode k of every row uses scene seed SEED + k")
    parser.add_argument("--workers", type=positive, default=None,
                        help="parallel workers (local: at most the cores, the default; ray: actors)")
    parser.add_argument("--backend", choices=("local", "ray"), default="local",
                        help="local: processes on this machine (default); ray: a Ray cluster at RAY_ADDRESS, else a "
                        "local Ray")
    parser.add_argument("--rows", default=None, metavar="P/E,...",
                        help="only these rows, e.g. TSO/env1,Random/env1 (default: all)")
    parser.add_argument("--json", action="store_true", help="end stdout with one JSON line: {rows: [...]}")
    from tso_app.commands.run import add_randomize

    add_randomize(parser)


def run(args: argparse.Namespace, cfg: AppConfig) -> int:
    from tso_app.cell.agents import agent_options_set
    from tso_app.commands.eval import available_cores
    from tso_app.runtime.console import Progress
    from tso_app.errors import BadInput
    from tso_app.evaluation.evaluate import EvalJob, evaluate, row
    from tso_app.evaluation.table import ROWS, print_table, with_paper

    rows = list(ROWS)
    if args.rows is not None:
        wanted = [w.strip() for w in args.rows.split(",") if w.strip()]
        if not wanted:
            raise BadInput("names no row; give rows as POLICY/ENV,... or leave --rows out for all", field="--rows")
        known = {f"{r.policy}/{r.env}" for r in ROWS}
        unknown = [w for w in wanted if w not in known]
        if unknown:
            raise BadInput(f"unknown row {unknown[0]!r}; rows: {', '.join(sorted(known))}", field="--rows")
        rows = [r for r in ROWS if f"{r.policy}/{r.env}" in wanted]
    if args.backend == "ray":
        from tso_app.evaluation.ray_backend import require_ray

        require_ray()
        workers = min(args.workers, args.episodes) if args.workers else None
    else:
        workers = min(args.workers or available_cores(), available_cores(), args.episodes)
    out = sys.stderr if args.json else sys.stdout
    root = Path(cfg.resolve_path(Path("policies/exported")))
    results, missing = [], []
    for r in rows:
        bundle = None
        if r.bundle is not None:
            bundle = root / r.bundle
            if not (bundle / "manifest.json").is_file():
                missing.append(f"{r.policy} {r.env}: no bundle at {bundle}")
                continue
        randomize = r.randomize or args.randomize
        print(f"tso-app table: {r.policy} on {r.env} ({r.protocol} rules, {r.mode} mode, randomize {randomize}), "
              f"{args.episodes} episodes", file=out)
        job = EvalJob(cfg, r.generator, args.seed, r.mode, None if bundle is None else str(bundle), r.baseline,
                      cfg.episode.max_steps, None, r.protocol, randomize)
        progress = Progress(args.episodes, label=f"{r.policy}/{r.env}")
        entries, desc, wall = evaluate(job, args.episodes, workers, lambda e: progress.update(e["outcome"] == "singulated"),
                                       backend=args.backend)
        res = row(entries, r.env, r.policy, r.protocol) | {"agent": desc.split(" (")[0], "wall_s": wall,
                                                           "randomize": randomize}
        options = agent_options_set(cfg, r.baseline)
        if options:
            res["agent_options"] = options
        results.append(with_paper(r, res))
    print_table(results, missing, out)
    if args.json:
        from tso_app.evaluation.table import proxy_gap

        print(dumps({"rows": results, "missing": missing, "seed": args.seed, "episodes": args.episodes,
                          "real_proxy_gap": proxy_gap(results)}))
    return 0
