"""The application: the state machine of DESIGN.md around observe -> decide -> plan -> move.

One method per state; each returns an Event and the next state comes from
tso_app.states.TRANSITIONS. Hardware faults raised inside a state become the FAULT event, so
every state can reach FAULT -> SAFE_STOP; SAFE_STOP always stops the robot and flushes the
record. The App knows nothing about which drivers it runs on: the Session hands it the
perception, the execution and the scene source.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from hardware.errors import HardwareFault
from tso_app.states import TERMINAL, Event, State, next_state

OUTCOMES = ("singulated", "fell", "lost", "timeout", "refused", "collision", "fault", "stopped", "dry_run")


@dataclass
class RunOptions:
    episodes: int = 1
    seed: int = 0
    env: str = "env1"
    max_steps: int = 15
    dry_run: bool = False
    confirm: bool = False
    # "visual" (the real robot's check) or "ground_truth" (the twin's, as in the paper's sims)
    success: str = "visual"
    # Episode outcomes that end the whole run as a fault (exit 3): a person at a real robot
    # wants to look when a plan is refused or the target is lost; evaluation just counts them.
    fault_outcomes: tuple[str, ...] = ("lost", "refused")
    verbose: bool = True
    indices: tuple[int, ...] | None = None  # which episodes (default: 0 .. episodes-1)


@dataclass
class Episode:
    index: int
    seed: int
    steps: int = 0  # actions attempted (a refused plan counts)
    outcome: str | None = None
    reason: str = ""
    observed: object = None
    decision: object = None
    plan: object = None
    step_log: dict = field(default_factory=dict)
    started: float = field(default_factory=time.perf_counter)
    visual_singulated: bool | None = None
    gt_singulated: bool | None = None
    gt_nearest: float | None = None

    def to_dict(self) -> dict:
        return {
            "episode": self.index,
            "seed": self.seed,
            "actions": self.steps,
            "outcome": self.outcome,
            "reason": self.reason,
            "visual_singulated": self.visual_singulated,
            "ground_truth_singulated": self.gt_singulated,
            "ground_truth_nearest_obstacle": self.gt_nearest,
            "wall_s": round(time.perf_counter() - self.started, 3),
        }


@dataclass
class RunResult:
    episodes: list[dict]
    exit_code: int
    fault: str = ""
    run_dir: str | None = None
    interrupted: bool = False

    def summary(self) -> dict:
        return summarize(self.episodes) | {"run_dir": self.run_dir, "fault": self.fault}


def summarize(episodes: list[dict]) -> dict:
    n = len(episodes)
    outcomes = {k: 0 for k in OUTCOMES}
    for e in episodes:
        outcomes[e["outcome"]] = outcomes.get(e["outcome"], 0) + 1
    wins = [e["actions"] for e in episodes if e["outcome"] == "singulated"]
    return {
        "episodes": n,
        "success_rate": (len(wins) / n) if n else 0.0,
        "mean_actions": float(np.mean(wins)) if wins else None,
        "std_actions": float(np.std(wins)) if wins else None,
        "outcomes": outcomes,
    }


class App:
    def __init__(self, session, agent, options: RunOptions, record=None, out=None, confirm_input=input):
        self.session = session
        self.agent = agent
        self.opt = options
        self.record = record
        self.out = out or sys.stdout
        self.confirm_input = confirm_input
        self.episode: Episode | None = None
        self.finished: list[dict] = []
        self.fault_message = ""
        self.exit_code = 0
        self.state = State.CONNECT
        self.trace: list[tuple[str, str]] = []  # (state, event) visited, for tests and records
        self._next_index = 0
        self._indices = tuple(options.indices) if options.indices is not None else tuple(range(options.episodes))
        self.on_episode_end = None  # optional callback(entry) (progress bars)

    # ---- the loop -------------------------------------------------------------------------
    def run(self) -> RunResult:
        interrupted = False
        while self.state != TERMINAL:
            handler = getattr(self, self.state.value.lower())
            try:
                event = handler()
            except HardwareFault as e:
                self.fault_message = " ".join(str(e).split())
                event = Event.FAULT
            except KeyboardInterrupt:
                interrupted = True
                self.fault_message = "stopped by Ctrl-C"
                if self.episode is not None and self.episode.outcome is None:
                    self._end_episode("stopped", "Ctrl-C")
                event = Event.QUIT
            self.trace.append((self.state.value, event.value))
            self.state = next_state(self.state, event)
        self.safe_stop()
        return RunResult(self.finished, 130 if interrupted else self.exit_code, self.fault_message,
                         str(self.record.path) if self.record else None, interrupted)

    def say(self, text: str) -> None:
        if self.opt.verbose:
            print(text, file=self.out, flush=True)

    # ---- states ---------------------------------------------------------------------------
    def connect(self) -> Event:
        self.session.connect()
        return Event.OK

    def home(self) -> Event:
        if self._next_index >= len(self._indices):
            return Event.FINISHED
        k = self._indices[self._next_index]
        self._next_index += 1
        seed = self.opt.seed + k
        info = self.session.begin_episode(self.opt.env, seed)
        if hasattr(self.agent, "reseed"):
            self.agent.reseed(seed)  # episode k gets the same random draws however runs are split
        self.episode = Episode(k, seed)
        if self.record:
            self.record.begin_episode(k, info | {"seed": seed, "env": self.opt.env})
        self.session.go_home()
        return Event.OK

    def observe(self) -> Event:
        from policies.mask import TargetNotVisible
        from policies.singulation import visual_singulated

        ep = self.episode
        ep.step_log = {"episode": ep.index, "step": ep.steps, "timings_ms": {}}
        try:
            observed = self.session.perception.observe()
        except TargetNotVisible as e:
            return self._end_episode("lost", f"target not visible: {e}")
        ep.observed = observed
        ep.step_log["timings_ms"].update(observed.timings_ms)
        obs = observed.obs
        vis = visual_singulated(obs)
        gt = self.session.ground_truth()
        ep.visual_singulated = vis.singulated
        ep.step_log["visual"] = {"singulated": vis.singulated, "min_distance": vis.min_distance,
                                 "target_xy": obs.target_xy, "target_height": obs.target_height}
        if gt is not None:
            ep.gt_singulated, ep.gt_nearest = gt.singulated, gt.nearest_obstacle_distance
            ep.step_log["ground_truth"] = {"singulated": gt.singulated, "fell": gt.target_fell,
                                           "nearest_obstacle": gt.nearest_obstacle_distance}
        self._save_observation(observed)
        if gt is not None and gt.target_fell or not obs.grid.on_table(obs.target_xy):
            return self._end_episode("fell", "target off the table")
        if self.opt.success == "ground_truth" and gt is not None:
            done, how = gt.singulated, f"nearest obstacle {gt.nearest_obstacle_distance * 100:.1f} cm (ground truth)"
        else:
            done, how = vis.singulated, f"nearest obstacle {vis.min_distance * 100:.1f} cm (visual)"
        if done:
            return self._end_episode("singulated", how)
        # The last allowed action is judged by the observation after it, so the step limit
        # is checked here, not right after the motion.
        if ep.steps >= self.opt.max_steps:
            return self._end_episode("timeout", f"not singulated after {ep.steps} actions")
        return Event.OK

    def decide(self) -> Event:
        ep = self.episode
        t0 = time.perf_counter()
        decision = self.agent.decide(ep.observed.obs)
        ep.step_log["timings_ms"]["decide"] = (time.perf_counter() - t0) * 1e3
        ep.decision = decision
        ep.steps += 1
        ep.step_log["decision"] = decision.to_dict()
        if not hasattr(decision.push, "segments"):
            ep.step_log["refused"] = f"{decision.primitive} invalid: {decision.push.reason}"
            return Event.REFUSED
        return Event.OK

    def plan(self) -> Event:
        ep = self.episode
        t0 = time.perf_counter()
        plan = self.session.execution.plan(ep.decision.push)
        ep.step_log["timings_ms"]["plan"] = (time.perf_counter() - t0) * 1e3
        ep.plan = plan
        ep.step_log["plan"] = plan.summary()
        if not plan.ok:
            ep.step_log["refused"] = plan.reason
            return Event.REFUSED
        return Event.OK

    def confirm(self) -> Event:
        if not self.opt.confirm:
            return Event.OK
        d = self.episode.decision
        answer = self.confirm_input(f"  {d.primitive} {_fmt_action(d)}: Enter = go, s = skip, q = stop > ").strip().lower()
        if answer == "q":
            self.fault_message = "stopped by the person at the confirmation prompt"
            self._end_episode("stopped", "stopped at the prompt")
            return Event.QUIT
        if answer == "s":
            self.episode.step_log["skipped"] = True
            return Event.SKIP
        return Event.OK

    def execute(self) -> Event:
        ep = self.episode
        if self.opt.dry_run:
            ep.step_log["executed"] = False
            return Event.OK
        t0 = time.perf_counter()
        result = self.session.execution.execute(ep.plan)
        ep.step_log["timings_ms"]["execute"] = (time.perf_counter() - t0) * 1e3
        ep.step_log["executed"] = True
        ep.step_log["execution"] = result
        return Event.OK

    def check(self) -> Event:
        ep = self.episode
        self._log_step()
        status = self.session.robot_status()
        if status is not None and not status.ok:
            raise HardwareFault(f"robot not ready after the motion: {status.mode.value} {status.message}".strip())
        if "refused" in ep.step_log:
            return self._end_episode("refused", ep.step_log["refused"])
        execution = ep.step_log.get("execution") or {}
        if execution.get("start_collision"):
            return self._end_episode("collision", "the finger hit an object at the push start")
        if self.opt.dry_run:
            return self._end_episode("dry_run", "dry run: planned, not moved")
        gt = self.session.ground_truth()
        if gt is not None and gt.target_fell:
            return self._end_episode("fell", "target off the table (ground truth)")
        return Event.OK

    def done(self) -> Event:
        ep = self.episode
        if ep.outcome in self.opt.fault_outcomes:
            self.fault_message = f"episode {ep.index + 1}: {ep.outcome}: {ep.reason}"
            return Event.FAULT
        return Event.NEXT_EPISODE if self._next_index < len(self._indices) else Event.FINISHED

    def fault(self) -> Event:
        self.session.stop_robot()
        if self.episode is not None and self.episode.outcome is None:
            self._end_episode("fault", self.fault_message)
        self.exit_code = 3
        return Event.OK

    def safe_stop(self) -> None:
        """Terminal: robot stopped, record flushed. Runs once, whatever led here."""
        if getattr(self, "_stopped", False):
            return
        self._stopped = True
        try:
            self.session.stop_robot()
        finally:
            if self.record:
                self.record.write_summary(self.summary())
                self.record.close()

    # ---- helpers ---------------------------------------------------------------------------
    def summary(self) -> dict:
        out = summarize(self.finished)
        out["run_dir"] = str(self.record.path) if self.record else None
        out["fault"] = self.fault_message
        out["trace"] = self.trace[-200:]
        return out

    def _end_episode(self, outcome: str, reason: str) -> Event:
        ep = self.episode
        ep.outcome, ep.reason = outcome, reason
        if ep.step_log and "decision" in ep.step_log and not ep.step_log.get("_logged"):
            self._log_step()
        gt = self.session.ground_truth()
        if gt is not None:
            ep.gt_singulated, ep.gt_nearest = gt.singulated, gt.nearest_obstacle_distance
        entry = ep.to_dict()
        self.finished.append(entry)
        if self.record:
            self.record.end_episode(entry)
            self.record.write_summary(self.summary())
        self.say(f"[episode {ep.index + 1}/{len(self._indices)}] {outcome} after {ep.steps} actions ({reason})")
        if self.on_episode_end is not None:
            self.on_episode_end(entry)
        return {
            "singulated": Event.SINGULATED, "fell": Event.FELL, "lost": Event.LOST,
            "timeout": Event.TIMEOUT, "refused": Event.REFUSED, "collision": Event.REFUSED,
            "dry_run": Event.REFUSED, "stopped": Event.QUIT, "fault": Event.FAULT,
        }[outcome]

    def _log_step(self) -> None:
        ep = self.episode
        log = ep.step_log
        if log.get("_logged"):
            return
        log["_logged"] = True
        entry = {k: v for k, v in log.items() if k != "_logged"}
        if self.record:
            self.record.log_step(entry)
            self._save_push_picture()
            traj = getattr(ep.plan, "trajectory", None) if "plan" in log else None
            if traj is not None:
                self.record.arrays(self.record.step_file(log["step"], "trajectory.npz"), times=traj.times,
                                   positions=traj.positions, segments=np.array(traj.segments))
        d = ep.decision
        t = log.get("timings_ms", {})
        what = f"{d.primitive} {_fmt_action(d)}" if d is not None else "-"
        status = log.get("refused") or ("skipped" if log.get("skipped") else ("planned only" if self.opt.dry_run else "moved"))
        ms = " ".join(f"{k} {v:.0f}" for k, v in t.items())
        self.say(f"  ep {ep.index + 1} step {log['step'] + 1:2d}  {what:<34s} {status}  [{ms} ms]")

    def _save_observation(self, observed) -> None:
        if not self.record:
            return
        from tso_app.visualize import depth_image, heightmap_image, state_image

        r, s = self.record, self.episode.steps
        if observed.frame is not None:
            r.image(r.step_file(s, "rgb.png"), observed.frame.color)
            r.image(r.step_file(s, "depth.png"), depth_image(observed.frame.depth))
        r.image(r.step_file(s, "heightmap.png"), heightmap_image(observed.obs.H))
        r.image(r.step_file(s, "V_push_target.png"), state_image(observed.obs.V_push_target))
        r.image(r.step_file(s, "V_push_obstacle.png"), state_image(observed.obs.V_push_obstacle))

    def _save_push_picture(self) -> None:
        from tso_app.visualize import push_image

        ep = self.episode
        if ep.observed is None:
            return
        d = ep.decision
        title = f"ep {ep.index + 1} step {ep.step_log['step'] + 1}: {d.primitive} {_fmt_action(d)}"
        q = {k: v for k, v in d.scores.items() if k in ("push_target", "push_obstacle", "slide")}
        if q:  # the learned agent's Q-values, one per primitive
            title += "\nQ: " + "  ".join(f"{k.replace('_', '-')} {v:.2f}" for k, v in q.items())
        img = push_image(ep.observed.obs, d.push, title)
        self.record.image(self.record.step_file(ep.step_log["step"], "push.png"), img)
        self.record.add_frame(img)


def _fmt_action(d) -> str:
    if d is None:
        return ""
    a = d.action
    if d.primitive == "push_target" and len(a) == 2:
        return f"theta={math.degrees(a[0]):6.1f} deg d={a[1] * 100:4.1f} cm"
    if d.primitive == "push_obstacle" and len(a) == 1:
        return f"theta={math.degrees(a[0]):6.1f} deg"
    return ""
