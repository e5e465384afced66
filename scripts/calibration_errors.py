"""Calibration errors against the twin's truth for several pose counts, with and without
depth noise, optionally with image noise (report figures for issue 6/9).

Each run is ``tso-app calibrate --fake`` on a twin whose true camera mount and table are
perturbed by seeded random offsets (mount: +-15 mm, +-3 deg per axis; table: +-20 mm, yaw
+-3 deg); the command starts from the nominal values only. Prints one row per (mount, depth
noise, poses): the mean and worst error over the seeds, the wall time of one calibration.

    PYTHONPATH=. MUJOCO_GL=egl python scripts/calibration_errors.py [--poses 5 10 15 25] [--seeds 3] [--mount wrist fixed]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import itertools
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tso_app import cli  # noqa: E402


def offsets(seed: int) -> list[str]:
    r = np.random.default_rng(1000 + seed)
    f = lambda v: "[" + ", ".join(f"{x:.4f}" for x in v) + "]"  # noqa: E731
    return ["--set", f"sim.mount_offset_xyz_m={f(r.uniform(-0.015, 0.015, 3))}",
            "--set", f"sim.mount_offset_rpy_deg={f(r.uniform(-3, 3, 3))}",
            "--set", f"sim.table_offset_xyz_m={f(r.uniform(-0.02, 0.02, 3))}",
            "--set", f"sim.table_yaw_deg={r.uniform(-3, 3):.3f}"]


def one(mount: str, poses: int, noise: float, image_noise: float, seed: int, folder: Path) -> dict:
    out = folder / f"{mount}_{poses}_{noise}_{image_noise}_{seed}.json"
    argv = ["calibrate", "--fake", "--mount", mount, "--poses", str(poses), "--depth-noise", str(noise),
            "--image-noise", str(image_noise), "--seed", str(seed), "--out", str(out), "--json", "--set", f'camera.mount="{mount}"', *offsets(seed)]
    buf = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
        code = cli.main(argv)
    wall = time.perf_counter() - t0
    if code != 0:
        raise SystemExit(f"{' '.join(argv)}: exit {code}")
    s = json.loads(buf.getvalue().strip().splitlines()[-1])
    e = s["twin_truth_error"]
    return {"mount_mm": e["mount"]["mm"], "mount_deg": e["mount"]["deg"], "table_mm": e["table"]["mm"],
            "table_deg": e["table"]["deg"], "used": s["poses_used"], "wall_s": wall}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, nargs="+", default=[5, 10, 15, 25])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--mount", nargs="+", default=["wrist"], choices=["wrist", "fixed"])
    ap.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.002], help="depth noise sigma, m")
    ap.add_argument("--image-noise", type=float, nargs="+", default=[0.0],
                    help="colour noise sigma, grey levels (each value is another set of rows)")
    args = ap.parse_args()
    print(f"{'mount':<6} {'image':>5} {'depth noise':>11} {'poses':>5} {'used':>5} | {'mount mm':>15} {'mount deg':>15} | "
          f"{'table mm':>15} {'table deg':>15} | {'wall s':>6}")
    print(f"{'':<6} {'noise':>5} {'':>11} {'':>5} {'':>5} | {'mean / worst':>15} {'mean / worst':>15} | "
          f"{'mean / worst':>15} {'mean / worst':>15} |")
    with tempfile.TemporaryDirectory() as tmp:
        for mount, img, noise, n in itertools.product(args.mount, args.image_noise, args.noise, args.poses):
            rows = [one(mount, n, noise, img, s, Path(tmp)) for s in range(args.seeds)]

            def cell(k: str, d: int) -> str:
                return f"{np.mean([r[k] for r in rows]):.{d}f} / {max(r[k] for r in rows):.{d}f}"

            print(f"{mount:<6} {img:>5.1f} {noise * 1000:>8.1f} mm {n:>5} {np.mean([r['used'] for r in rows]):>5.1f} | "
                  f"{cell('mount_mm', 3):>15} {cell('mount_deg', 4):>15} | {cell('table_mm', 3):>15} "
                  f"{cell('table_deg', 4):>15} | {np.mean([r['wall_s'] for r in rows]):>6.1f}", flush=True)

if __name__ == "__main__":
    main()
