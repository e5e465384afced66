"""The twin's calibration residuals and depth-plane correction over seeds (the nominal arm,
[calibration] poses, the default depth noise), and under two faults: the board's printed size
entered 2 % wrong (--set calibration.board_square_m, the twin's board stays as printed) and
raised depth noise. What [calibration] max_residual_* and max_table_correction_mm are set from.

    env PYTHONPATH=. python tests/scripts/calibration_spread.py [SEEDS]
"""
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import contextlib  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from tso_app.cli import main  # noqa: E402


def calibrate(extra, seed: int) -> dict:
    out = Path(tempfile.mkdtemp()) / "calibration.json"
    buf, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
        rc = main(["calibrate", "--fake", "--json", "--seed", str(seed), "--out", str(out), *extra])
    lines = buf.getvalue().strip().splitlines()
    if not lines:
        return {"rc": rc, "error": err.getvalue().strip().splitlines()[-1:]}
    doc = json.loads(out.read_text()) if out.exists() else {}
    plane = doc.get("table_plane") or {}
    return {"rc": rc, **json.loads(lines[-1]), "correction_mm": plane.get("correction_mm"),
            "correction_deg": plane.get("correction_deg")}


seeds = range(int(sys.argv[1]) if len(sys.argv) > 1 else 10)
cases = {"nominal": [], "board 2 % large": ["--set", "calibration.board_square_m=0.0408",
                                            "--set", "calibration.board_marker_m=0.0306"],
         "depth noise 10 mm": ["--depth-noise", "0.010"], "depth noise 15 mm": ["--depth-noise", "0.015"],
         "depth noise 20 mm": ["--depth-noise", "0.020"]}
for name, extra in cases.items():
    rows = [calibrate(extra, s) for s in seeds]
    ok = [r for r in rows if "residual_px" in r]
    if not ok:
        print(f"{name:18s} failed: {rows[0]}")
        continue
    def col(k):  # noqa: E306
        return np.array([float(r[k]) for r in ok if r.get(k) is not None])
    for k in ("residual_px", "residual_mm", "residual_deg", "correction_mm"):
        v = col(k)
        if not len(v):
            print(f"{name:18s} {k:14s} none (no depth-plane fit)")
            continue
        print(f"{name:18s} {k:14s} median {np.median(v):8.4f}  max {v.max():8.4f}  (n={len(v)})")
    t = [r["twin_truth_error"] for r in ok]
    print(f"{name:18s} truth error: mount max {max(x['mount']['mm'] for x in t):.3f} mm, table max "
          f"{max(x['table']['mm'] for x in t):.3f} mm")
