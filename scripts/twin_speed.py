"""Speed of the twin against another checkout of the project, measured in one process,
interleaved (scene by scene, push by push), so machine load hits both alike.

    git archive <commit> | tar -x -C /tmp/base          # the checkout to compare with
    PYTHONPATH=. MUJOCO_GL=egl python scripts/twin_speed.py --baseline /tmp/base [--seeds 200] [--pushes 300]

Scenes: each checkout generates seed k of each env in turn (which one goes first alternates);
the scenes are compared too (identical JSON or not). Pushes: the heuristic plays Env-1
episodes on this checkout's fingertip twin; before each push the state is copied into the
baseline's twin of the same scene, and both execute the same contact paths (each at its own
[sim] step). Bare physics: mj_step on a copy of each settled start scene, at each step, and
the time inside mj_step during the pushes themselves.
Wall and process CPU times are both reported (CPU time is what another job on the core
cannot steal), with the load average before and after.
"""

from __future__ import annotations

import argparse
import copy
import importlib
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

TOPS = ("hardware", "policies", "tso_app", "calibration")
MODULES = ("tso_app.config", "tso_app.cell", "tso_app.cell.session", "policies.agents", "hardware.sim.scenes")


def _ours(name: str) -> bool:
    return name.split(".")[0] in TOPS


class Checkout:
    """The project's packages imported from one folder, kept apart from any other checkout's:
    inside ``with checkout:`` sys.modules holds this one's (lazy imports resolve to it too)."""

    def __init__(self, root: Path):
        self.root = str(root)
        saved = {k: sys.modules.pop(k) for k in list(sys.modules) if _ours(k)}
        sys.path.insert(0, self.root)
        try:
            for m in MODULES:
                importlib.import_module(m)
        finally:
            sys.path.remove(self.root)
        self.mods = {k: sys.modules.pop(k) for k in list(sys.modules) if _ours(k)}
        sys.modules.update(saved)
        for k, m in self.mods.items():
            f = getattr(m, "__file__", None) or ""
            if f and not Path(f).resolve().is_relative_to(Path(self.root).resolve()):
                raise RuntimeError(f"{k} came from {f}, not from {self.root} (is the package installed in site-packages?)")

    def __enter__(self):
        self._saved = {k: sys.modules.pop(k) for k in list(sys.modules) if _ours(k)}
        sys.modules.update(self.mods)
        sys.path.insert(0, self.root)
        return self

    def __exit__(self, *exc):
        for k in [k for k in sys.modules if _ours(k)]:
            self.mods[k] = sys.modules.pop(k)
        sys.path.remove(self.root)
        sys.modules.update(self._saved)

    def __getitem__(self, name: str):
        return self.mods[name]


def _timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, (time.perf_counter() - w) * 1e3, (time.process_time() - c) * 1e3


def _summary(v) -> dict:
    v = np.asarray(v, float)
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "mean": float(np.mean(v)),
            "max": float(np.max(v)), "n": int(len(v))}


def scenes(checkouts: dict, envs, seeds: int) -> dict:
    res = {name: {env: {"wall": [], "cpu": [], "hugged": []} for env in envs} for name in checkouts}
    same = {env: 0 for env in envs}
    settings = {}
    for name, co in checkouts.items():
        with co:
            cfg = co["tso_app.config"].load_config(None)
            for env in envs:
                settings[name, env] = co["tso_app.cell"].twin_settings(cfg, "fingertip", env)
    order = list(checkouts)
    for env in envs:
        for seed in range(seeds):
            js = {}
            for name in (order if seed % 2 == 0 else order[::-1]):
                co, ts = checkouts[name], settings[name, env]
                with co:
                    sc, w, c = _timed(lambda: co["hardware.sim.scenes"].generate_scene(env, seed, ts.cell, ts.generator))
                res[name][env]["wall"].append(w)
                res[name][env]["cpu"].append(c)
                res[name][env]["hugged"].append(bool(sc.info["hugged"]))
                js[name] = sc.to_json()
            same[env] += len(set(js.values())) == 1
    out = {}
    for name in checkouts:
        out[name] = {}
        for env in envs:
            r = res[name][env]
            h = np.array(r["hugged"])
            wall = np.array(r["wall"])
            out[name][env] = {"wall_ms": _summary(wall), "cpu_ms": _summary(r["cpu"]),
                              "hugged_wall_ms_median": float(np.median(wall[h])) if h.any() else None,
                              "unhugged_wall_ms_median": float(np.median(wall[~h])) if (~h).any() else None,
                              "hugged_fraction": float(h.mean())}
    out["identical_scenes"] = {env: f"{same[env]}/{seeds}" for env in envs}
    return out


def _copy_state(src_data, dst_world) -> None:
    import mujoco

    for f in ("qpos", "qvel", "act", "ctrl", "qacc_warmstart", "xfrc_applied"):
        getattr(dst_world.data, f)[:] = getattr(src_data, f)
    dst_world.data.time = src_data.time
    mujoco.mj_forward(dst_world.model, dst_world.data)


class _StepClock:
    """Adds the wall time spent inside mujoco.mj_step (the bare physics of the very pushes) to
    acc["physics"] while active (about 0.3 us per call of its own)."""

    def __init__(self, acc: dict):
        self.acc = acc

    def __enter__(self):
        import mujoco

        self._step = step = mujoco.mj_step
        acc = self.acc

        def timed(*a, **k):
            t = time.perf_counter()
            step(*a, **k)
            acc["physics"] += time.perf_counter() - t

        mujoco.mj_step = timed
        return self

    def __exit__(self, *exc):
        import mujoco

        mujoco.mj_step = self._step


def pushes(checkouts: dict, n_pushes: int, max_per_episode: int = 4) -> dict:
    import mujoco

    names = list(checkouts)
    main = names[0]  # the episodes run on the first checkout (this one)
    sessions = {}
    for name, co in checkouts.items():
        with co:
            cfg = co["tso_app.config"].load_config(None)
            sessions[name] = co["tso_app.cell.session"].build_session(cfg, fake=True, mode="fingertip", env="env1")
    with checkouts[main]:
        agent = checkouts[main]["policies.agents"].HeuristicAgent(sessions[main].spec)
    res = {name: {"wall": [], "cpu": [], "sim": [], "bare": [], "physics": 0.0} for name in names}
    k = 0
    done = 0
    while done < n_pushes:
        s = sessions[main]
        with checkouts[main]:
            s.begin_episode("env1", k, 0, 1)
        scene = s.twin.scene
        for name in names[1:]:
            with checkouts[name]:
                sessions[name].twin.load(scene)
        for name in names:  # bare physics on the settled start scene, at each checkout's step
            w = sessions[name].twin.world
            d = copy.copy(w.data)
            n = int(round(0.5 / w.model.opt.timestep))
            _, wall, _ = _timed(lambda: mujoco.mj_step(w.model, d, nstep=n))
            res[name]["bare"].append(n / (wall / 1e3))
        k += 1
        for _ in range(max_per_episode):
            with checkouts[main]:
                dec = agent.decide(s.perception.observe().obs)
                if not hasattr(dec.push, "segments"):
                    break
                plan = s.execution.plan(dec.push)
                if not plan.ok:
                    break
            before = copy.copy(s.twin.world.data)  # the state every checkout pushes from
            for name in (names if done % 2 == 0 else names[::-1]):
                if name != main:
                    _copy_state(before, sessions[name].twin.world)
                with checkouts[name], _StepClock(res[name]):
                    r, wall, cpu = _timed(lambda: sessions[name].execution.execute(plan))
                res[name]["wall"].append(wall)
                res[name]["cpu"].append(cpu)
                res[name]["sim"].append(r["sim_time"])
            done += 1
            if s.ground_truth().singulated or s.ground_truth().target_fell:
                break
    out = {}
    for name in names:
        r = res[name]
        dt = sessions[name].twin.world.model.opt.timestep
        steps = float(np.mean(r["sim"])) / dt
        bare = float(np.median(r["bare"]))
        per_s = len(r["wall"]) / (sum(r["wall"]) / 1e3)
        per_s_cpu = len(r["cpu"]) / (sum(r["cpu"]) / 1e3)
        out[name] = {"timestep_s": dt, "push_wall_ms": _summary(r["wall"]), "push_cpu_ms": _summary(r["cpu"]),
                     "pushes_per_s": per_s, "pushes_per_cpu_s": per_s_cpu, "push_sim_s": float(np.mean(r["sim"])),
                     "steps_per_push": steps, "bare_steps_per_s": bare, "bound_pushes_per_s": bare / steps,
                     "fraction_of_bound": per_s / (bare / steps),
                     # inside mj_step during the pushes themselves (contacts of the push included)
                     "push_physics_steps_per_s": steps * len(r["wall"]) / r["physics"],
                     "physics_share_of_push_wall": r["physics"] / (sum(r["wall"]) / 1e3)}
    for s in sessions.values():
        s.close()
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--baseline", type=Path, help="another checkout to compare with (its root folder)")
    p.add_argument("--seeds", type=int, default=100, help="seeds per env (default 100)")
    p.add_argument("--pushes", type=int, default=200, help="pushes (default 200)")
    p.add_argument("--envs", nargs="+", default=["env1", "env2", "env3"])
    p.add_argument("--skip", nargs="*", default=[], choices=["scenes", "pushes"])
    p.add_argument("--out", type=Path, help="also write the figures as JSON")
    args = p.parse_args(argv)
    here = Path(__file__).resolve().parents[1]
    checkouts = {"this": Checkout(here)}
    if args.baseline:
        checkouts["baseline"] = Checkout(args.baseline)
    out = {"load_before": os.getloadavg(), "cpus": os.cpu_count()}
    if "scenes" not in args.skip:
        out["scenes"] = scenes(checkouts, args.envs, args.seeds)
    if "pushes" not in args.skip:
        out["pushes"] = pushes(checkouts, args.pushes)
    out["load_after"] = os.getloadavg()
    text = json.dumps(out, indent=1)
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
