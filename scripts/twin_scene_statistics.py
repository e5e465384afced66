"""Statistics of the twin's generated scenes, to show that a change to the generator keeps them.

    # one row per seed (JSON lines), from whichever checkout PYTHONPATH points at:
    PYTHONPATH=. MUJOCO_GL=egl python scripts/twin_scene_statistics.py generate --env env1 --seeds 400 --out new.jsonl
    # the same from another checkout (e.g. the commit before the change, unpacked under /tmp):
    PYTHONPATH=/tmp/base MUJOCO_GL=egl python scripts/twin_scene_statistics.py generate ... --out old.jsonl
    # compare: mean +- SE, quantiles, two-sample Kolmogorov-Smirnov, and the paired shift per seed
    python scripts/twin_scene_statistics.py compare old.jsonl new.jsonl

Each scene is loaded into a fingertip-mode twin of the packaged config and measured from the
twin's ground truth, so both checkouts are measured the same way. Seed k of an env draws the
same first placement in both (one generator per seed), so the per-seed differences are paired.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

# What is compared, in order; the discrete ones are counts or flags.
FIELDS = ("objects", "removed", "attempts", "hugged", "target_pixels", "nearest_obstacle_mm", "clutter",
          "within_d_sing", "touching", "obstacle_centre_mm", "tilted", "max_top_mm", "target_offset_mm")


def scene_row(twin, scene, d_sing: float) -> dict:
    from policies.full_state import clutter_measure

    twin.load(scene)
    gt = twin.ground_truth(d_sing)
    w = twin.world
    poses = w.poses()
    t = poses[scene.target.name][:3, 3]
    dists = np.array(list(gt.obstacle_distances.values()) or [np.inf])
    centres = [np.linalg.norm(poses[o.name][:2, 3] - t[:2]) for o in scene.obstacles]
    tops = [poses[o.name][2, 3] + np.abs(poses[o.name][2, :3]) @ np.asarray(o.half_size) for o in scene.objects]
    tilted = sum(1 for o in scene.objects if poses[o.name][2, 2] < math.cos(math.radians(5.0)))
    return {
        "env": scene.env, "seed": scene.seed,
        "objects": len(scene.objects), "removed": int(scene.info["removed"]), "attempts": int(scene.info["attempts"]),
        "hugged": int(bool(scene.info["hugged"])), "target_pixels": int(scene.info["target_pixels"]),
        "nearest_obstacle_mm": float(gt.nearest_obstacle_distance) * 1e3,
        "clutter": clutter_measure(gt.obstacle_distances),
        "within_d_sing": int((dists <= d_sing).sum()), "touching": int((dists <= 0.002).sum()),
        "obstacle_centre_mm": float(np.mean(centres)) * 1e3 if centres else float("nan"),
        "tilted": int(tilted), "max_top_mm": float(max(tops)) * 1e3,
        "target_offset_mm": float(np.linalg.norm(t[:2])) * 1e3,
    }


def generate(args) -> int:
    import time

    from tso_app.cell import make_twin
    from tso_app.config import load_config

    cfg = load_config(args.config)
    for item in args.set:
        from tso_app.config import apply_overrides, parse_override

        cfg = apply_overrides(cfg, *parse_override(item))
    twin = make_twin(cfg, "fingertip", args.env)
    gen = twin.settings.generator
    from hardware.sim.scenes import generate_scene

    out = open(args.out, "w") if args.out else sys.stdout
    for seed in range(args.seed0, args.seed0 + args.seeds):
        t0 = time.perf_counter()
        scene = generate_scene(args.env, seed, twin.settings.cell, gen)
        ms = (time.perf_counter() - t0) * 1e3
        row = scene_row(twin, scene, cfg.episode.d_sing) | {"ms": ms}
        out.write(json.dumps(row) + "\n")
        out.flush()
    return 0


def _ks(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Two-sample Kolmogorov-Smirnov statistic and its asymptotic p-value (conservative for
    discrete data)."""
    a, b = np.sort(a), np.sort(b)
    x = np.concatenate([a, b])
    d = float(np.max(np.abs(np.searchsorted(a, x, side="right") / len(a) - np.searchsorted(b, x, side="right") / len(b))))
    ne = len(a) * len(b) / (len(a) + len(b))
    lam = (math.sqrt(ne) + 0.12 + 0.11 / math.sqrt(ne)) * d
    if lam < 1e-3:
        return d, 1.0
    p = 2 * sum((-1) ** (k - 1) * math.exp(-2 * k * k * lam * lam) for k in range(1, 101))
    return d, float(min(1.0, max(0.0, p)))


def _load(path: str) -> dict[tuple, dict]:
    rows = [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]
    return {(r["env"], r["seed"]): r for r in rows}


def compare(args) -> int:
    A, B = _load(args.a), _load(args.b)
    keys = sorted(set(A) & set(B))
    envs = sorted({k[0] for k in keys})
    q = (5, 25, 50, 75, 95)
    for env in envs:
        ks = [k for k in keys if k[0] == env]
        print(f"\n{env}: {len(ks)} seeds (A = {args.a}, B = {args.b})")
        print(f"{'':20s} {'mean A +- SE':>18s} {'mean B +- SE':>18s}  {'quantiles 5/25/50/75/95 A':>32s}  {'B':>32s}"
              f"  {'KS D':>5s} {'p':>5s}  {'paired B-A +- SE':>18s} {'same':>5s}")
        for f in FIELDS + (("ms",) if args.times else ()):
            a = np.array([A[k][f] for k in ks], float)
            b = np.array([B[k][f] for k in ks], float)
            ok = np.isfinite(a) & np.isfinite(b)
            a, b = a[ok], b[ok]
            d, p = _ks(a, b)
            diff = b - a
            se = lambda v: float(np.std(v, ddof=1) / math.sqrt(len(v)))  # noqa: E731
            fmt = lambda v: "/".join(f"{x:.3g}" for x in np.percentile(v, q))  # noqa: E731
            same = float(np.mean(diff == 0))
            print(f"{f:20s} {a.mean():9.3f} +- {se(a):5.3f} {b.mean():9.3f} +- {se(b):5.3f}  {fmt(a):>32s}  {fmt(b):>32s}"
                  f"  {d:5.3f} {p:5.3f}  {diff.mean():+9.3f} +- {se(diff):5.3f} {same:5.2f}")
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("generate", help="one JSON line of statistics per seed")
    g.add_argument("--env", default="env1")
    g.add_argument("--seeds", type=int, default=300)
    g.add_argument("--seed0", type=int, default=0)
    g.add_argument("--config", default=None)
    g.add_argument("--out", default=None)
    g.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one config value (e.g. sim.timestep=0.004: the generators' step)")
    c = sub.add_parser("compare", help="compare two files of rows, seed by seed")
    c.add_argument("a")
    c.add_argument("b")
    c.add_argument("--times", action="store_true", help="also compare the generation times (same machine, same load only)")
    args = p.parse_args(argv)
    return generate(args) if args.cmd == "generate" else compare(args)


if __name__ == "__main__":
    sys.exit(main())
