"""``tso-app bench``: speed and quality figures of the twin, features and motion.

Suites: scenes (generation time), physics (steps/s), render (RGB+depth frame time),
fingertip (push time, pushes/s and the bare physics bound), features (heightmap/observation time), plan (IK/plan time and arm
fingertip tracking error), singulation (visual vs ground-truth agreement), decision (every
stage of one decision, median and 95th percentile, from a frame in memory to a gated
trajectory), arm (arm-mode twin pushes per second), eval (episodes per hour with 1 and 2
workers). ``--json`` ends stdout with one object: the suites by name, and the headline
figures at its top level (tso_app.evaluation.bench.HEADLINE, and peak_rss_mb). The numbers depend on
the machine; run on an idle machine to compare.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import TYPE_CHECKING

from tso_app.commands import positive
from tso_app.errors import BadInput
from tso_app.runtime.record import dumps

if TYPE_CHECKING:
    from tso_app.config import AppConfig

SUITE_NAMES = ("scenes", "physics", "render", "fingertip", "features", "plan", "singulation", "soak",
               "decision", "arm", "eval")
# Long suites, run only when named.
LONG_SUITES = ("singulation", "soak")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("suites", nargs="*", metavar="SUITE",
                        help=f"which to run (default: all but {' and '.join(LONG_SUITES)}): {', '.join(SUITE_NAMES)}")
    parser.add_argument("--scenes", type=positive, default=200, help="scenes for the singulation suite (default 200)")
    parser.add_argument("--episodes", type=positive, default=500, help="episodes for the soak suite (default 500)")
    parser.add_argument("--json", action="store_true", help="end stdout with one JSON line of all figures")


def run(args: argparse.Namespace, cfg: AppConfig) -> int:
    from tso_app.evaluation import bench

    unknown = [s for s in args.suites if s not in SUITE_NAMES]
    if unknown:
        raise BadInput(f"unknown suite {unknown[0]!r}; choose from {', '.join(SUITE_NAMES)}", field="SUITE")
    suites = args.suites or [s for s in SUITE_NAMES if s not in LONG_SUITES]
    results = {}
    out = sys.stderr if args.json else sys.stdout
    for name in suites:
        t0 = time.perf_counter()
        fn = bench.SUITES[name]
        if name == "singulation":
            res = fn(cfg, scenes=args.scenes)
        elif name == "soak":
            res = fn(cfg, episodes=args.episodes)
        else:
            res = fn(cfg)
        results[name] = res
        print(f"{name} ({time.perf_counter() - t0:.0f} s):", file=out)
        for k, v in _flat(res):
            print(f"  {k:<48s} {_fmt(v)}", file=out)
    top = bench.headline(results)
    print("headline:", file=out)
    for k, v in top.items():
        print(f"  {k:<48s} {_fmt(v)}", file=out)
    if args.json:
        print(dumps({**results, **top}))
    return 0


def _flat(d, prefix=""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flat(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)
