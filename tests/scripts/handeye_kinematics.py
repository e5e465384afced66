"""What an arm's kinematic calibration does to hand-eye calibration in the twin: `calibrate --fake`
(wrist camera, the default poses) on the nominal arm, then on an arm with the deltas of
tests/test_arm_kinematics.py (5.5 mm at the tool at home) with the flange poses from the arm's
own kinematics (the fit on: the driver's fitted model equals the controller's), then with the
flange poses from the nominal DH table (the fit off). For each: the residuals, and the mount's
and the table's error against the twin's truth.

    env PYTHONPATH=. python tests/scripts/handeye_kinematics.py [SEEDS]
"""
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported (the twin robot below)

import contextlib  # noqa: E402
import io
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from test_arm_kinematics import DELTAS  # noqa: E402

import hardware.sim.robot  # noqa: E402
from hardware.ur5e.dh import fk_dh  # noqa: E402
from tso_app.cli import main  # noqa: E402

SET = ["--set", f"sim.dh_delta_a_m={list(DELTAS.a)}", "--set", f"sim.dh_delta_d_m={list(DELTAS.d)}",
       "--set", f"sim.dh_delta_alpha_deg={[round(math.degrees(v), 6) for v in DELTAS.alpha]}",
       "--set", f"sim.dh_delta_theta_deg={[round(math.degrees(v), 6) for v in DELTAS.theta]}"]
true_flange = hardware.sim.robot.TwinRobot.flange_pose


def nominal_flange(self):
    return fk_dh(self.joint_positions())


def calibrate(extra, seed: int) -> dict:
    out = Path(tempfile.mkdtemp()) / "calibration.json"
    buf = io.StringIO()
    err = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
        rc = main(["calibrate", "--fake", "--json", "--seed", str(seed), "--out", str(out), *extra])
    if not buf.getvalue().strip():
        raise SystemExit(f"calibrate failed ({rc}): {err.getvalue()[-500:]}")
    return {"rc": rc, **json.loads(buf.getvalue().strip().splitlines()[-1])}


seeds = range(int(sys.argv[1]) if len(sys.argv) > 1 else 3)
rows = {}
for name, extra, flange in (("nominal arm", [], true_flange), ("deltas, fit on", SET, true_flange),
                            ("deltas, fit off", SET, nominal_flange)):
    hardware.sim.robot.TwinRobot.flange_pose = flange
    rows[name] = [calibrate(extra, s) for s in seeds]
hardware.sim.robot.TwinRobot.flange_pose = true_flange
print(f"{'case':18s} {'rc':>4s} {'px':>7s} {'mm':>7s} {'deg':>8s} {'mount mm':>9s} {'mount deg':>9s} {'table mm':>9s}")
for name, results in rows.items():
    for r in results:
        t = r["twin_truth_error"]
        print(f"{name:18s} {r['rc']:4d} {r['residual_px']:7.3f} {r['residual_mm']:7.3f} {r['residual_deg']:8.4f} "
              f"{t['mount']['mm']:9.3f} {t['mount']['deg']:9.4f} {t['table']['mm']:9.3f}")
    med = lambda key: float(np.median([r[key] for r in results]))  # noqa: E731
    print(f"{name:18s} median residual {med('residual_px'):.3f} px / {med('residual_mm'):.3f} mm / "
          f"{med('residual_deg'):.4f} deg")
