"""Benchmarks of the twin, the features and the motion: the speed and quality figures that the
notes report. Each returns plain dicts; `tso-app bench` prints them and can write JSON."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np


def _ms(fn, n: int = 1):
    t0 = time.perf_counter()
    out = None
    for _ in range(n):
        out = fn()
    return (time.perf_counter() - t0) * 1e3 / n, out


def scene_generation(cfg, seeds: int = 200) -> dict:
    """Wall time of one generated scene per env (seeds 0..seeds-1): median, p95, mean, max, the
    median CPU time, and the medians of the scenes drawn with and without the hug (the hug's
    0.3 s of contact-rich physics is most of a hugged scene's time, so the overall median
    depends on how many of the seeds are hugged: 70 % of seeds 0-39, 50 % of 0-199)."""
    from tso_app.cell import make_twin

    out = {}
    for env in ("env1", "env2", "env3"):
        tw = make_twin(cfg, "fingertip", env)
        times, cpu, objects, hugged = [], [], [], []
        for s in range(seeds):
            c0 = time.process_time()
            t, scene = _ms(lambda: tw.new_scene(env, s))
            cpu.append((time.process_time() - c0) * 1e3)
            times.append(t)
            objects.append(len(scene.objects))
            hugged.append(bool(scene.info.get("hugged")))
        t, h = np.array(times), np.array(hugged)
        out[env] = {"median_ms": float(np.median(t)), "p95_ms": float(np.percentile(t, 95)),
                    "cpu_median_ms": float(np.median(cpu)),
                    "mean_ms": float(np.mean(t)), "max_ms": float(np.max(t)),
                    "hugged_median_ms": float(np.median(t[h])) if h.any() else None,
                    "unhugged_median_ms": float(np.median(t[~h])) if (~h).any() else None,
                    "hugged_fraction": float(h.mean()), "mean_objects": float(np.mean(objects)), "scenes": seeds}
    return out


def physics(cfg, seconds: float = 2.0) -> dict:
    """Steps per second of the settled Env-1 scene (14-ish boxes) in both modes, with a push
    in flight for the fingertip mode so contacts are active."""
    from tso_app.cell import make_twin

    out = {}
    for mode in ("fingertip", "arm"):
        tw = make_twin(cfg, mode)
        tw.new_scene("env1", 0)
        w = tw.world
        n = int(seconds / w.model.opt.timestep)
        t, _ = _ms(lambda: w.step(n))
        out[mode] = {"steps_per_s": n / (t / 1e3), "timestep_s": w.model.opt.timestep, "contacts": int(w.data.ncon)}
    return out


def rendering(cfg, repeats: int = 5) -> dict:
    from tso_app.cell import make_twin, twin_camera

    out = {}
    tw = make_twin(cfg, "arm")
    tw.new_scene("env1", 0)
    cam = twin_camera(cfg, tw)
    cam.capture()
    out[f"wrist_{cfg.camera.width}x{cfg.camera.height}_rgb_depth_ms"] = _ms(cam.capture, repeats)[0]
    cam.stop()
    tf = make_twin(cfg, "fingertip")
    tf.new_scene("env1", 0)
    cam = twin_camera(cfg, tf, "overhead")
    cam.capture()
    out["overhead_640x480_rgb_depth_ms"] = _ms(cam.capture, repeats)[0]
    cam.stop()
    return out


def fingertip_push(cfg, pushes: int = 200) -> dict:
    """Fingertip-mode pushes of the heuristic on Env-1 scenes: wall time of the push itself
    (at push speed, the hold, settling until nothing moves), pushes per second on this core,
    and the bound bare physics sets at this step (steps per second of the settled scenes the
    episodes start from, over the mean steps per push)."""
    import copy

    import mujoco

    from policies.agents import HeuristicAgent
    from tso_app.cell.session import build_session

    s = build_session(cfg, fake=True, mode="fingertip", env="env1")
    agent = HeuristicAgent(s.spec)
    dt = s.twin.settings.timestep
    times, cpu, sim, obs_t, bare = [], [], [], [], []
    k = 0
    while len(times) < pushes:
        s.begin_episode("env1", k, 0, 1)
        k += 1
        w = s.twin.world
        d = copy.copy(w.data)  # the settled scene, stepped bare (its own copy)
        n = int(round(0.5 / dt))
        t0 = time.perf_counter()
        mujoco.mj_step(w.model, d, nstep=n)
        bare.append(n / (time.perf_counter() - t0))
        for _ in range(3):
            t, o = _ms(s.perception.observe)
            obs_t.append(t)
            dec = agent.decide(o.obs)
            if not hasattr(dec.push, "segments"):
                break
            plan = s.execution.plan(dec.push)
            if not plan.ok:
                break
            c0 = time.process_time()
            t, r = _ms(lambda: s.execution.execute(plan))
            cpu.append(time.process_time() - c0)
            times.append(t)
            sim.append(r["sim_time"])
    s.close()
    steps = float(np.mean(sim)) / dt
    bare_rate = float(np.median(bare))
    per_s = len(times) / (sum(times) / 1e3)
    bound = bare_rate / steps
    # Wall time is what a run takes; CPU time is what another job on the core cannot take away.
    return {"pushes_per_s": per_s, "pushes_per_cpu_s": len(cpu) / sum(cpu), "push_wall_ms": float(np.mean(times)), "push_wall_ms_median": float(np.median(times)),
            "push_sim_s": float(np.mean(sim)), "timestep_s": dt, "steps_per_push": steps,
            "bare_steps_per_s": bare_rate, "bare_physics_bound_pushes_per_s": bound,
            "fraction_of_bound": per_s / bound,
            "top_view_observation_ms": float(np.mean(obs_t)), "pushes": len(times)}


def features(cfg, repeats: int = 5) -> dict:
    """Heightmap + mask + V from a rendered 1280x720 wrist frame, and from 640x480."""
    from policies.features import observe_rgbd
    from policies.heightmap import heightmap_from_rgbd
    from tso_app.cell import feature_spec, make_twin, twin_camera

    spec = feature_spec(cfg)
    grid = spec.grid()
    tw = make_twin(cfg, "arm")
    tw.new_scene("env1", 0)
    out = {}
    for w, h in ((cfg.camera.width, cfg.camera.height), (640, 360)):
        cam = twin_camera(cfg, tw, size=(w, h))
        f = cam.capture()
        cam.stop()
        T = tw.world.T_table_base @ f.T_base_camera
        out[f"heightmap_{w}x{h}_ms"] = _ms(lambda: heightmap_from_rgbd(f, T, grid, spec), repeats)[0]
        out[f"observe_rgbd_{w}x{h}_ms"] = _ms(lambda: observe_rgbd(f, T, grid, spec, walls=False), repeats)[0]
    return out


def planning(cfg, pushes: int = 10) -> dict:
    """IK/plan time per push and the arm-mode fingertip tracking error along the pushes."""
    from policies.agents import HeuristicAgent
    from tso_app.cell.session import build_session

    s = build_session(cfg, fake=True, mode="arm", env="env1")
    s.connect()
    agent = HeuristicAgent(s.spec)
    plan_ms, exec_ms, mean_err, max_err, ik_err, refused = [], [], [], [], [], 0
    k = 0
    while len(exec_ms) < pushes and k < 4 * pushes:
        s.begin_episode("env1", 100 + k, 0, 1)
        k += 1
        for _ in range(2):
            o = s.perception.observe()
            d = agent.decide(o.obs)
            if not hasattr(d.push, "segments"):
                break
            t, plan = _ms(lambda: s.execution.plan(d.push))
            plan_ms.append(t)
            if not plan.ok:
                refused += 1
                break
            ik_err.append(plan.info["ik_max_position_error_m"])
            t, r = _ms(lambda: s.execution.execute(plan))
            exec_ms.append(t)
            tr = r.get("fingertip_tracking") or {}
            if tr:
                mean_err.append(tr["mean_m"])
                max_err.append(tr["max_m"])
    s.close()
    return {"plan_ms_mean": float(np.mean(plan_ms)), "plan_ms_max": float(np.max(plan_ms)),
            "ik_max_position_error_m": float(np.max(ik_err)) if ik_err else None,
            "execute_ms_mean": float(np.mean(exec_ms)), "refused": refused, "plans": len(plan_ms),
            "tracking_mean_m": float(np.mean(mean_err)) if mean_err else None,
            "tracking_max_m": float(np.max(max_err)) if max_err else None}


def singulation_agreement(cfg, scenes: int = 200, seed0: int = 1000) -> dict:
    """Visual singulation check (wrist camera, 1280x720, at the observation pose) against the
    twin's ground truth, on scenes pushed 0-4 times by the heuristic so both answers occur.
    Also compares the camera's features with the top view used in fingertip mode."""
    from hardware.sim.scene import ObjectSpec, SceneSpec
    from policies.agents import HeuristicAgent
    from policies.features import observe_rgbd
    from policies.mask import TargetNotVisible
    from policies.singulation import visual_singulated
    from tso_app.cell import feature_spec, make_twin, twin_camera
    from tso_app.cell.session import build_session

    spec = feature_spec(cfg)
    grid = spec.grid()
    s = build_session(cfg, fake=True, mode="fingertip", env="env1")
    agent = HeuristicAgent(spec)
    arm = make_twin(cfg, "arm")
    rng = np.random.default_rng(seed0)
    tp = fp = tn = fn = lost = 0
    v_diff, xy_diff = [], []
    cam = None
    for i in range(scenes):
        s.begin_episode("env1", seed0 + i, 0, 1)
        for _ in range(int(rng.integers(0, 5))):
            try:
                d = agent.decide(s.perception.observe().obs)
            except TargetNotVisible:
                break
            if not hasattr(d.push, "segments"):
                break
            s.execution.execute(s.execution.plan(d.push))
            if s.ground_truth().target_fell:
                break
        gt = s.ground_truth()
        if gt.target_fell:
            continue
        w = s.twin.world
        objs = [ObjectSpec(o.name, o.half_size, tuple(w.object_pose(o.name)[:3, 3]),
                           _quat(w.object_pose(o.name)[:3, :3]), o.is_target, o.rgba, o.mass)
                for o in s.twin.scene.objects if w.object_pose(o.name)[2, 3] > -0.01]
        arm.load(SceneSpec("env1", seed0 + i, objs))
        if cam is None:
            cam = twin_camera(cfg, arm)
        f = cam.capture()
        try:
            obs = observe_rgbd(f, arm.world.T_table_base @ f.T_base_camera, grid, spec, walls=False)
        except TargetNotVisible:
            lost += 1
            continue
        vis = visual_singulated(obs).singulated
        truth = arm.ground_truth(spec.d_sing).singulated
        tp += vis and truth
        tn += (not vis) and (not truth)
        fp += vis and not truth
        fn += (not vis) and truth
        try:
            ray = s.perception.observe().obs
            v_diff.append(float(np.abs(ray.V_push_target - obs.V_push_target).mean()))
            xy_diff.append(float(np.linalg.norm(ray.target_xy - obs.target_xy)))
        except TargetNotVisible:
            pass
    if cam is not None:
        cam.stop()
    n = tp + tn + fp + fn
    return {"scenes": n, "agreement": (tp + tn) / n if n else None, "true_singulated": tp + fn,
            "visual_says_singulated_wrongly": fp, "visual_misses_singulated": fn, "target_not_visible": lost,
            "top_view_vs_camera_V_mean_abs_diff": float(np.mean(v_diff)) if v_diff else None,
            "top_view_vs_camera_target_xy_diff_m": float(np.mean(xy_diff)) if xy_diff else None}


def _rss_mb() -> float:
    """This process's resident memory, MB (Linux /proc; 0 where there is none)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def soak(cfg, episodes: int = 500, warmup: int = 50) -> dict:
    """``episodes`` fingertip-mode episodes of the shipped policy in this one process (what a
    long eval does): no crash, and resident memory after ``warmup`` episodes against the end."""
    from tso_app.evaluation.evaluate import EvalJob, evaluate

    job = EvalJob(cfg, cfg.episode.env, 0, "fingertip", None, None, cfg.episode.max_steps)
    marks: dict[int, float] = {}

    def on_episode(e):
        n = len(marks) + 1
        marks[n] = _rss_mb()

    entries, desc, wall = evaluate(job, episodes, workers=1, on_episode=on_episode)
    rss0, rss1 = marks[min(warmup, len(marks))], marks[len(marks)]
    wins = sum(e["outcome"] == "singulated" for e in entries)
    return {"episodes": len(entries), "agent": desc.split(" (")[0], "success_rate": wins / len(entries),
            "rss_mb_after_warmup": rss0, "rss_mb_end": rss1, "rss_growth_after_warmup": (rss1 - rss0) / rss0,
            "rss_mb_max": max(marks.values()), "wall_s": wall,
            "rss_mb_every_50": [round(marks[k], 1) for k in sorted(marks) if k % 50 == 0]}


def _quat(R):
    from hardware.sim.cell import matrix_quat

    return matrix_quat(R)


SUITES = {
    "scenes": scene_generation,
    "physics": physics,
    "render": rendering,
    "fingertip": fingertip_push,
    "features": features,
    "plan": planning,
    "singulation": singulation_agreement,
    "soak": soak,
}


# ---- one decision, stage by stage; throughput; memory ------------------------------------------

def _stats(values_ms) -> dict:
    """Median and 95th percentile (ms) of a list of wall times; empty: None."""
    v = np.asarray(list(values_ms), dtype=float)
    if v.size == 0:
        return {"median_ms": None, "p95_ms": None, "n": 0}
    return {"median_ms": float(np.median(v)), "p95_ms": float(np.percentile(v, 95)), "n": int(v.size)}


DECISION_STAGES = ("heightmap_and_mask", "visual_states", "encoder", "policies", "ik_plan", "trajectory",
                   "perception_policy", "plan", "decision")


def decision(cfg, scenes: int = 12, repeats: int = 8) -> dict:
    """One decision of the app, stage by stage, on the arm-mode twin with the wrist camera at
    the configured size and the configured policy.

    The frames of ``scenes`` scenes are captured at the observation pose (the capture, the
    twin's render, is timed on its own); then each frame is decided ``repeats`` times from
    memory, after one untimed pass: heightmap and mask, visual states (target geometry, V,
    finger map), encoder, policies (validity, policy and Q-networks, push geometry), IK plan
    (waypoints and their IK), trajectory (time scaling and the safety gate). ``decision`` is
    the whole of it, from the frame in memory to a gated trajectory (decisions whose push is
    invalid, or whose plan is refused, are counted and left out)."""
    from policies.features import observe_rgbd
    from policies.mask import TargetNotVisible
    from tso_app.cell.agents import make_agent
    from tso_app.cell.session import build_session

    env = cfg.episode.env
    s = build_session(cfg, fake=True, mode="arm", env=env)
    try:
        s.connect()
        agent, desc = make_agent(cfg, s.spec, None, None)
        perception, planner, robot = s.perception, s.execution.planner, s.execution.robot
        frames, capture = [], []
        for k in range(scenes):
            s.begin_episode(env, k, 0, 1)
            s.go_home()
            t0 = time.perf_counter()
            frame = perception.camera.capture(perception.timeout_s)
            capture.append((time.perf_counter() - t0) * 1e3)
            frames.append((k, frame, perception.camera_pose_in_table(), robot.joint_positions()))
        times: dict[str, list[float]] = {k: [] for k in DECISION_STAGES}
        per_waypoint, waypoints = [], []
        lost = invalid = refused = 0
        for r in range(repeats + 1):
            for k, frame, T, q in frames:
                agent.reseed(k)
                stages: dict = {}
                t0 = time.perf_counter()
                try:
                    obs = observe_rgbd(frame, T, perception.grid, perception.spec, walls=perception.walls,
                                       timings=stages)
                except TargetNotVisible:
                    lost += r == 0
                    continue
                d = agent.decide(obs)
                t1 = time.perf_counter()
                if not hasattr(d.push, "segments"):
                    invalid += r == 0
                    continue
                plan = planner.plan_push(d.push, q)
                t2 = time.perf_counter()
                if not plan.ok:
                    refused += r == 0
                    continue
                if r == 0:
                    continue  # warm-up
                nets = getattr(agent, "last_timings", {})
                times["heightmap_and_mask"].append(stages["heightmap"] + stages["mask"])
                times["visual_states"].append(stages["visual_states"])
                times["encoder"].append(nets.get("encoder", 0.0))
                times["policies"].append(nets.get("policies", (t1 - t0) * 1e3 - sum(stages.values())))
                times["ik_plan"].append(plan.info["ik_ms"])
                times["trajectory"].append(plan.info["trajectory_ms"])
                times["perception_policy"].append((t1 - t0) * 1e3)
                times["plan"].append((t2 - t1) * 1e3)
                times["decision"].append((t2 - t0) * 1e3)
                per_waypoint.append(plan.info["ik_ms"] / max(plan.info["waypoints"], 1))
                waypoints.append(plan.info["waypoints"])
    finally:
        s.close()
    h, w = frames[0][1].depth.shape if frames else (0, 0)
    return {"agent": desc.split(" (")[0], "frame": f"{w}x{h}", "scenes": scenes, "repeats": repeats,
            "capture": _stats(capture), **{k: _stats(v) for k, v in times.items()},
            "ik_ms_per_waypoint": float(np.median(per_waypoint)) if per_waypoint else None,
            "waypoints_median": float(np.median(waypoints)) if waypoints else None,
            "target_not_visible": lost, "invalid": invalid, "refused": refused}


def arm_pushes(cfg, pushes: int = 12) -> dict:
    """Pushes per wall-clock second of the arm-mode twin: the configured policy's pushes
    planned and executed (the motion from the observation pose and back, with its physics),
    only the execution timed."""
    from policies.mask import TargetNotVisible
    from tso_app.cell.agents import make_agent
    from tso_app.cell.session import build_session

    env = cfg.episode.env
    s = build_session(cfg, fake=True, mode="arm", env=env)
    exec_ms, sim_s = [], []
    try:
        s.connect()
        agent, desc = make_agent(cfg, s.spec, None, None)
        k = 0
        while len(exec_ms) < pushes and k < 4 * pushes:
            s.begin_episode(env, 200 + k, 0, 1)
            agent.reseed(200 + k)
            k += 1
            for _ in range(3):
                s.go_home()
                try:
                    d = agent.decide(s.perception.observe().obs)
                except TargetNotVisible:
                    break
                if not hasattr(d.push, "segments"):
                    break
                plan = s.execution.plan(d.push)
                if not plan.ok:
                    break
                t, _ = _ms(lambda: s.execution.execute(plan))
                exec_ms.append(t)
                sim_s.append(plan.trajectory.duration)
    finally:
        s.close()
    total = sum(exec_ms) / 1e3
    return {"agent": desc.split(" (")[0], "pushes": len(exec_ms), "push_wall_ms": _stats(exec_ms),
            "push_motion_s_mean": float(np.mean(sim_s)) if sim_s else None,
            "pushes_per_s": len(exec_ms) / total if total > 0 else None}


def eval_throughput(cfg, episodes: int = 12) -> dict:
    """Episodes per hour of ``tso-app eval`` (fingertip mode, the configured policy, the
    configured env), with 1 and with 2 worker processes (start-up included), and the peak
    resident memory of a worker."""
    from tso_app.evaluation.evaluate import EvalJob, evaluate

    job = EvalJob(cfg, cfg.episode.env, 0, "fingertip", None, None, cfg.episode.max_steps)
    out: dict = {"episodes": episodes}
    for workers in (1, 2):
        entries, desc, wall = evaluate(job, episodes, workers=workers)
        out["agent"] = desc.split(" (")[0]
        out[f"workers_{workers}"] = {"wall_s": wall, "episodes_per_hour": len(entries) / wall * 3600.0,
                                     "outcomes": [e["outcome"] for e in entries]}
    out["same_outcomes_1_and_2_workers"] = out["workers_1"]["outcomes"] == out["workers_2"]["outcomes"]
    out["peak_rss_mb_worker"] = _peak_rss_mb(children=True)
    return out


def _peak_rss_mb(children: bool = False) -> float:
    """Peak resident memory (MB) of this process, or of its largest finished child."""
    import resource

    who = resource.RUSAGE_CHILDREN if children else resource.RUSAGE_SELF
    return resource.getrusage(who).ru_maxrss / 1024.0  # KiB on Linux


# Top-level figures of ``tso-app bench --json``: name -> (suite, path into its dict).
HEADLINE = {
    "decision_ms_median": ("decision", ("decision", "median_ms")),
    "decision_ms_p95": ("decision", ("decision", "p95_ms")),
    "perception_policy_ms_median": ("decision", ("perception_policy", "median_ms")),
    "perception_policy_ms_p95": ("decision", ("perception_policy", "p95_ms")),
    "plan_ms_median": ("decision", ("plan", "median_ms")),
    "plan_ms_p95": ("decision", ("plan", "p95_ms")),
    "capture_ms_median": ("decision", ("capture", "median_ms")),
    "ik_ms_per_waypoint": ("decision", ("ik_ms_per_waypoint",)),
    "scene_ms_median": ("scenes", ("env1", "median_ms")),
    "fingertip_pushes_per_s": ("fingertip", ("pushes_per_s",)),
    "arm_pushes_per_s": ("arm", ("pushes_per_s",)),
    "episodes_per_hour_1_worker": ("eval", ("workers_1", "episodes_per_hour")),
    "episodes_per_hour_2_workers": ("eval", ("workers_2", "episodes_per_hour")),
}


def headline(results: dict) -> dict:
    """The top-level figures from the suites that ran (see HEADLINE), and the peak resident
    memory of this process and its workers (``peak_rss_mb``)."""
    out: dict = {}
    for key, (suite, path) in HEADLINE.items():
        v = results.get(suite)
        for p in path:
            v = v.get(p) if isinstance(v, dict) else None
        if v is not None:
            out[key] = v
    out["peak_rss_mb"] = max(_peak_rss_mb(), _peak_rss_mb(children=True))
    return out


SUITES.update({
    "decision": decision,
    "arm": arm_pushes,
    "eval": eval_throughput,
})
