"""The step report: what a run writes about each step, into its record (the step's line,
the camera's look, the heightmap and visual states, the push picture, the trajectories) and
onto the console (one line per step). The App hands it each episode; it decides nothing."""

from __future__ import annotations

import numpy as np


def step_status(log: dict, dry_run: bool) -> str:
    """What became of a step, for its console line: refused / invalid (why), skipped, planned
    only, moved, or moved and ended early by the arm driver's push guard."""
    status = (log.get("refused") or log.get("invalid") or ("skipped" if log.get("skipped") else
              ("planned only" if dry_run else "moved")))
    guard = (log.get("execution") or {}).get("guard_stop")
    if guard:
        status = f"moved; ended early at {guard['force_n']:.0f} N (push guard {guard['guard_n']:.0f} N), lifted off"
    return status


class StepReport:
    def __init__(self, session, record, say, dry_run: bool) -> None:
        self.session = session
        self.record = record
        self.say = say
        self.dry_run = dry_run

    def describe(self, d) -> str:
        """A decision's action in words (its primitive's own description)."""
        from policies.agents.base import describe_action

        return describe_action(d.primitive, d.action, self.session.spec) if d is not None else ""

    def log_step(self, ep) -> None:
        """The step's record line, its push picture and trajectories, and its console line (once)."""
        log = ep.step_log
        if log.get("_logged"):
            return
        log["_logged"] = True
        entry = {k: v for k, v in log.items() if k != "_logged"}
        if self.record:
            self.record.log_step(entry)
            self._push_picture(ep)
            self._trajectories(ep, log)
        d = ep.decision
        t = log.get("timings_ms", {})
        what = f"{d.primitive} {self.describe(d)}" if d is not None else "-"
        ms = " ".join(f"{k} {v:.0f}" for k, v in t.items())
        self.say(f"  ep {ep.index + 1} step {log['step'] + 1:2d}  {what:<34s} {step_status(log, self.dry_run)}  [{ms} ms]")

    def _trajectories(self, ep, log: dict) -> None:
        """The step's planned trajectory, and the lift off a push guard made it run instead of
        the rest of it (``retreat.npz``), each as times, joint positions and segment names."""
        runs = [("trajectory.npz", getattr(ep.plan, "trajectory", None) if "plan" in log else None)]
        if "guard_stop" in (log.get("execution") or {}):
            runs.append(("retreat.npz", getattr(self.session.execution, "last_retreat", None)))
        for name, traj in runs:
            if traj is not None:
                self.record.arrays(self.record.step_file(log["step"], name), times=traj.times,
                                   positions=traj.positions, segments=np.array(traj.segments))

    def frame(self, ep, frame) -> None:
        """The camera's look (colour and depth) into the record: every observation's, and the one
        that lost the target, so that a person sees what the camera saw."""
        if not self.record or frame is None:
            return
        from tso_app.runtime.visualize import depth_image

        r, s = self.record, ep.steps
        r.image(r.step_file(s, "rgb.png"), frame.color)
        r.image(r.step_file(s, "depth.png"), depth_image(frame.depth))

    def observation(self, ep, observed) -> None:
        """The observation's frame, heightmap and visual states into the record."""
        if not self.record:
            return
        from tso_app.runtime.visualize import heightmap_image, state_image

        r, s = self.record, ep.steps
        self.frame(ep, observed.frame)
        r.image(r.step_file(s, "heightmap.png"), heightmap_image(observed.obs.H))
        r.image(r.step_file(s, "V_push_target.png"), state_image(observed.obs.V_push_target))
        r.image(r.step_file(s, "V_push_obstacle.png"), state_image(observed.obs.V_push_obstacle))

    def _push_picture(self, ep) -> None:
        from policies.primitives import REGISTRY
        from tso_app.runtime.visualize import push_image

        if ep.observed is None:
            return
        d = ep.decision
        title = f"ep {ep.index + 1} step {ep.step_log['step'] + 1}: {d.primitive} {self.describe(d)}"
        q = {k: v for k, v in d.scores.items() if k in REGISTRY}
        if q:  # the learned agent's Q-values, one per primitive
            title += "\nQ: " + "  ".join(f"{k.replace('_', '-')} {v:.2f}" for k, v in q.items())
        obs, frame = ep.observed.obs, ep.observed.frame
        base = None
        if frame is not None and ep.observed.T_table_camera is not None:
            # the whole table's colour (the observation has it only above the table level)
            from policies.heightmap import heightmap_from_rgbd

            base = heightmap_from_rgbd(frame, ep.observed.T_table_camera, obs.grid, obs.spec)[1]
        img = push_image(obs, d.push, title, base=base)
        self.record.image(self.record.step_file(ep.step_log["step"], "push.png"), img)
        self.record.add_frame(img)
