"""Push by push: does a twin variant do what the reference twin does, from the same state?

    PYTHONPATH=. MUJOCO_GL=egl python scripts/twin_push_agreement.py --baseline /tmp/base \
        --variants baseline@0.001 this@0.002 this@0.004 [--agent heuristic|random] [--env env1] [--episodes 80]

The reference is the baseline checkout at its own [sim] step. An agent plays episodes on it;
before each push the state (positions, velocities, controls, warm start) is copied into each
variant's twin of the same scene (CHECKOUT@STEP: that checkout with its fingertip step set to
STEP), every variant executes the same contact paths, and the episode goes on from the
reference. Printed per variant: simulated time per push, how often the push singulated the
target / made it fall / was stopped by force, how often that agrees with the reference, and
how far the boxes end from the reference's (the target, and the box that ends farthest).
Then the same agreements between every pair of variants.
"""

from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from twin_speed import Checkout, _copy_state  # noqa: E402


def _session(co: Checkout, env: str, step: float | None):
    with co:
        cfg = co["tso_app.config"].load_config(None)
        if step is not None:
            # The fingertip twin's step: [sim] fingertip_timestep where the checkout has it.
            key = "fingertip_timestep" if "fingertip_timestep" in type(cfg.sim).model_fields else "timestep"
            cfg = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={key: step})})
        return co["tso_app.cell.session"].build_session(cfg, fake=True, mode="fingertip", env=env), cfg


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--baseline", type=Path, required=True, help="the reference checkout (its root folder)")
    p.add_argument("--variants", nargs="+", default=["baseline@0.001", "this@0.002", "this@0.004"])
    p.add_argument("--agent", default="heuristic", choices=["heuristic", "random"])
    p.add_argument("--env", default="env1")
    p.add_argument("--episodes", type=int, default=80)
    p.add_argument("--pushes", type=int, default=6, help="at most this many pushes per episode")
    args = p.parse_args(argv)
    checkouts = {"this": Checkout(Path(__file__).resolve().parents[1]), "baseline": Checkout(args.baseline)}
    ref, cfg = _session(checkouts["baseline"], args.env, None)
    with checkouts["baseline"]:
        from importlib import import_module

        agent, _ = import_module("tso_app.cell.agents").make_agent(cfg, ref.spec, None, args.agent, 0)
    variants = {}
    for v in args.variants:
        name, _, step = v.partition("@")
        variants[v] = (checkouts[name], _session(checkouts[name], args.env, float(step))[0])
    names = ["reference"] + list(variants)
    rows = []
    for ep in range(args.episodes):
        with checkouts["baseline"]:
            ref.begin_episode(args.env, ep, 0, 1)
        scene = ref.twin.scene
        for co, s in variants.values():
            with co:
                s.twin.load(scene)
        for _ in range(args.pushes):
            with checkouts["baseline"]:
                dec = agent.decide(ref.perception.observe().obs)
                if not hasattr(dec.push, "segments"):
                    break
                plan = ref.execution.plan(dec.push)
                if not plan.ok:
                    break
            before = copy.copy(ref.twin.world.data)
            out = {}
            for v, (co, s) in variants.items():
                _copy_state(before, s.twin.world)
                with co:
                    r = s.execution.execute(plan)
                    out[v] = (r, s.ground_truth(), s.twin.world.poses())
            with checkouts["baseline"]:
                r = ref.execution.execute(plan)
                out["reference"] = (r, ref.ground_truth(), ref.twin.world.poses())
            rows.append(out)
            if out["reference"][1].singulated or out["reference"][1].target_fell:
                break
    target = "target"

    def far(a, b):
        on = [n for n in a[2] if a[2][n][2, 3] > -0.1]
        return (float(np.linalg.norm(a[2][target][:2, 3] - b[2][target][:2, 3])) * 1e3,
                max(float(np.linalg.norm(a[2][n][:2, 3] - b[2][n][:2, 3])) for n in on) * 1e3)

    print(f"{len(rows)} pushes, {args.episodes} {args.env} episodes, {args.agent} agent; reference: the baseline at its step")
    print(f"{'':16s} {'sim s':>6s} {'sing':>5s} {'fell':>5s} {'force':>5s} {'agree sing':>10s} {'agree fell':>10s}"
          f" {'target mm p50/p90':>18s} {'farthest box mm p50/p90':>24s}")
    for n in names:
        sim = np.mean([o[n][0]["sim_time"] for o in rows])
        sing = np.mean([o[n][1].singulated for o in rows])
        fell = np.mean([o[n][1].target_fell for o in rows])
        force = np.mean([o[n][0]["stopped_by_force"] for o in rows])
        ags = np.mean([o[n][1].singulated == o["reference"][1].singulated for o in rows])
        agf = np.mean([o[n][1].target_fell == o["reference"][1].target_fell for o in rows])
        d = np.array([far(o[n], o["reference"]) for o in rows])
        print(f"{n:16s} {sim:6.3f} {sing:5.3f} {fell:5.3f} {force:5.3f} {ags:10.3f} {agf:10.3f}"
              f" {np.median(d[:, 0]):8.2f}/{np.percentile(d[:, 0], 90):8.2f} {np.median(d[:, 1]):11.2f}/{np.percentile(d[:, 1], 90):11.2f}")
    print("\npairwise: singulation agreement; farthest box mm p50/p90")
    print(f"{'':16s}" + "".join(f" {n:>22s}" for n in names))
    for a in names:
        cells = []
        for b in names:
            ag = np.mean([o[a][1].singulated == o[b][1].singulated for o in rows])
            d = np.array([far(o[a], o[b])[1] for o in rows])
            cells.append(f"{ag:.3f} {np.median(d):6.2f}/{np.percentile(d, 90):6.2f}")
        print(f"{a:16s}" + "".join(f" {c:>22s}" for c in cells))
    for s in [ref] + [s for _, s in variants.values()]:
        s.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
