"""The application: the state machine of docs/design.md around observe -> decide -> plan -> move.

One method per state; each returns an Event and the next state comes from
tso_app.runtime.states.TRANSITIONS. Every way out reaches SAFE_STOP, which stops the robot and writes
the record's summary once, whatever led there:

- a hardware fault raised inside a state becomes the FAULT event (exit 3);
- an outcome a person must look at (the target lost, a plan refused: ``attention_outcomes``)
  ends the run after its episode (exit 4); a plan the robot controller's own safety limits
  refuse before it moves (``hardware.errors.OutsideSafetyLimits``) is a refused plan too;
- Ctrl-C, SIGTERM and SIGHUP (``Interrupted``; the CLI turns the two signals into it,
  tso_app.runtime.stopping) end the run after the safe stop (exit 130 / 143 / 129); a signal during the
  safe stop does not cut it short (the first one, after a run that ended well or by the
  person's stop, still ends it with its exit code);
- the person's "q", Ctrl-D or a terminal gone (EIO) at a prompt (tso_app.runtime.prompt) ends it
  normally;
- a BadInput raised while running (a setting that refuses every twin scene) goes through the
  safe stop, with the summary's status "bad input" and exit code 2, and is raised again;
- any other exception (a bug) still goes through the safe stop, with the summary's status
  "error", and is raised again with ``run_dir`` set so the CLI can say where the record is.

The App knows nothing about which drivers it runs on: the Session hands it the perception, the
execution and the scenes. Episodes end by the one outcome rule, ``policies.outcome``.
"""

from __future__ import annotations

import sys
import time

from hardware.errors import DriverUnavailable, HardwareFault, OutsideSafetyLimits
from hardware.liveness import check_in
from tso_app.errors import EXIT_ATTENTION, EXIT_BAD_INPUT, EXIT_HARDWARE, EXIT_OK, BadInput, Interrupted, RunStopped
from tso_app.runtime.prompt import ask
from tso_app.runtime.report import StepReport
from tso_app.runtime.run_types import Episode, RunOptions, RunResult, _distance, summarize
from tso_app.runtime.stopping import hold_signals, signal_received
from tso_app.runtime.states import TERMINAL, Event, State, next_state

_OUTCOME_EVENTS = {
    "singulated": Event.SINGULATED, "fell": Event.FELL, "lost": Event.LOST, "timeout": Event.TIMEOUT,
    "refused": Event.REFUSED, "collision": Event.COLLISION, "empty": Event.REFUSED, "dry_run": Event.REFUSED,
    "stopped": Event.QUIT,
    "fault": Event.FAULT,
}


class App:
    def __init__(self, session, agent, options: RunOptions, record=None, out=None, confirm_input=None):
        self.session = session
        self.agent = agent
        self.opt = options
        self.report = StepReport(session, record, self.say, options.dry_run)
        self.record = record
        self.out = out or sys.stdout
        self.confirm_input = confirm_input
        self.episode: Episode | None = None
        self.finished: list[dict] = []
        self.fault_message = ""
        self.exit_code = EXIT_OK
        self.status = "done"
        self.state = State.CONNECT
        self.trace: list[tuple[str, str]] = []  # (state, event) visited, for tests and records
        self._next_index = 0
        self._indices = tuple(options.indices) if options.indices is not None else tuple(range(options.episodes))
        self._stopped = False
        self.on_episode_end = None  # optional callback(entry) (progress bars)
        self.on_state = None  # optional callback(state, event) after every state (viewers)

    @property
    def record(self):
        """The run record (None: no record); the step report writes into the same one."""
        return self._record

    @record.setter
    def record(self, record) -> None:
        self._record = record
        self.report.record = record

    # ---- the loop -------------------------------------------------------------------------
    def run(self) -> RunResult:
        try:
            while self.state != TERMINAL:
                check_in()  # the main loop is alive (hardware.liveness: a driver feeds its watchdog)
                event = self._step()
                self.trace.append((self.state.value, event.value))
                if self.on_state is not None:
                    self.on_state(self.state, event)
                self.state = next_state(self.state, event)
        except KeyboardInterrupt as e:  # between two states: the same safe stop
            e = Interrupted.of(e)
            self.status, self.exit_code, self.fault_message = "interrupted", e.exit_code, f"stopped by {e.name}"
        except Exception as e:
            stop = signal_received()  # after a stop signal, whatever a library made of it
            if stop is None or isinstance(e, BadInput):
                self._stop_after(e)
                raise
            self.status, self.exit_code, self.fault_message = "interrupted", stop.exit_code, f"stopped by {stop.name}"
        except BaseException as e:
            self._stop_after(e)
            raise
        self.safe_stop()
        return RunResult(self.finished, self.exit_code, self.fault_message,
                         str(self.record.path) if self.record else None, self.status == "interrupted", self.status)

    def _stop_after(self, e: BaseException) -> None:
        """A bug (exit 1), or a setting found wrong only while running (BadInput, exit 2): still
        stop safely, and let the CLI report it, with the record's folder."""
        if isinstance(e, BadInput):
            self.status, self.exit_code, self.fault_message = "bad input", e.exit_code, str(e)
        elif isinstance(e, DriverUnavailable):  # the CLI's exit 2 too: a driver's input (a file
            # it cannot play) or a library that cannot load; the record says the same
            self.status, self.exit_code = "bad input", EXIT_BAD_INPUT
            self.fault_message = " ".join(str(e).split())
        else:
            self.status = "error"
            self.fault_message = f"internal error: {type(e).__name__}: {' '.join(str(e).split())}"
        self.safe_stop()
        if self.record is not None:
            e.run_dir = str(self.record.path)  # type: ignore[attr-defined]

    def _step(self) -> Event:
        handler = getattr(self, self.state.value.lower())
        try:
            return handler()
        except RunStopped as e:  # a person chose to stop at a prompt; a replayed recording ended
            self.status = "stopped"
            self.fault_message = str(e)
            if self.episode is not None and self.episode.outcome is None:
                self._end_episode("stopped", str(e))
            return Event.QUIT
        except HardwareFault as e:
            self.fault_message = " ".join(str(e).split())
            return Event.FAULT
        except KeyboardInterrupt as e:  # Ctrl-C, SIGTERM, SIGHUP (tso_app.errors.Interrupted)
            return self._interrupted(Interrupted.of(e))
        except Exception as e:  # after a stop signal: the signal's stop, whatever a library
            # turned its exception into (numpy raises TypeError from an interrupted comparison)
            stop = signal_received()
            if stop is None or isinstance(e, BadInput):
                raise
            return self._interrupted(stop)

    def _interrupted(self, e: Interrupted) -> Event:
        """A stop signal inside a state: the episode under way ends "stopped", then the safe stop."""
        self.status = "interrupted"
        self.exit_code = e.exit_code
        self.fault_message = f"stopped by {e.name}"
        if self.episode is not None and self.episode.outcome is None:
            self._end_episode("stopped", e.name)
        return Event.QUIT

    def say(self, text: str) -> None:
        if self.opt.verbose:
            print(text, file=self.out, flush=True)

    # ---- states ---------------------------------------------------------------------------
    def connect(self) -> Event:
        self.session.connect()
        for d in self.session.devices():  # which arm and camera (each read by its driver at connect)
            self.say(f"  {d['device']}: {d['model']}, serial {d['serial'] or '-'}, {d['firmware']}")
            note = d.get("settings", {}).get("note")
            if note:
                self.say(f"  {d['device']}: {note}")
            warning = d.get("settings", {}).get("warning")
            if warning:
                self._warn(f"  warning: {d['device']}: {warning}")
        checks = getattr(getattr(self.session, "robot", None), "connect_checks", "")
        if checks:
            self.say(f"  robot {checks}")
        return Event.OK

    def home(self) -> Event:
        if self._next_index >= len(self._indices):
            return Event.FINISHED
        k = self._indices[self._next_index]
        seed = self.opt.seed + k
        info = self.session.begin_episode(self.opt.env, seed, self._next_index, len(self._indices))
        self._next_index += 1
        if hasattr(self.agent, "reseed"):
            self.agent.reseed(seed)  # episode k gets the same random draws however runs are split
        self.episode = Episode(k, seed, randomization=info.get("randomization"))
        if self.record:
            self.record.begin_episode(k, info | {"seed": seed, "env": self.opt.env})
        self.session.go_home()
        return Event.OK

    def observe(self) -> Event:
        from policies.mask import TargetNotVisible
        from policies.outcome import StepFacts, episode_outcome
        from policies.singulation import visual_singulated

        ep = self.episode
        ep.step_log = {"episode": ep.index, "step": ep.steps, "timings_ms": {}}
        observed, lost = None, ""
        try:
            observed = self.session.perception.observe()
        except TargetNotVisible as e:
            lost = f"target not visible: {e}"
            self.report.frame(self.episode, e.frame)
        gt = self.session.ground_truth()
        vis = None
        if observed is not None:
            ep.observed = observed
            ep.step_log["timings_ms"].update(observed.timings_ms)
            obs = observed.obs
            vis = visual_singulated(obs)
            ep.visual_singulated = vis.singulated
            ep.step_log["visual"] = {"singulated": vis.singulated, "min_distance": _distance(vis.min_distance),
                                     "target_xy": obs.target_xy, "target_height": obs.target_height}
            if obs.table_level is not None:
                ep.step_log["visual"]["table_level"] = obs.table_level.to_dict()
                self._check_depth_noise(obs.table_level)
            self.report.observation(self.episode, observed)
        if gt is not None:
            ep.gt_singulated, ep.gt_nearest = gt.singulated, gt.nearest_obstacle_distance
            ep.step_log["ground_truth"] = {"singulated": gt.singulated, "fell": gt.target_fell,
                                           "nearest_obstacle": _distance(gt.nearest_obstacle_distance)}
        moved = None
        if gt is not None and ep.last_truth is not None and ep.steps > 0:
            from hardware.sim.ground_truth import largest_displacement

            moved = largest_displacement(ep.last_truth, gt)
        ep.last_truth = gt
        facts = StepFacts(
            actions=ep.steps, max_steps=self.opt.max_steps, start_collision=ep.last_collision, moved=moved,
            refused=ep.last_refused, target_visible=observed is not None,
            target_on_table=None if observed is None else bool(observed.obs.grid.on_table(observed.obs.target_xy)),
            fell=None if gt is None else gt.target_fell,
            singulated_visual=None if vis is None else vis.singulated,
            singulated_ground_truth=None if gt is None else gt.singulated,
        )
        end = episode_outcome(facts, self.opt.success, self.opt.protocol)
        if end is None:
            return Event.OK
        reason = end.reason
        if end.outcome == "lost":
            reason = lost or reason
        elif end.outcome == "singulated":
            d = gt.nearest_obstacle_distance if end.reason == "ground truth" else vis.min_distance
            reason = f"nearest obstacle {d * 100:.1f} cm ({end.reason})"
        return self._end_episode(end.outcome, reason)

    def decide(self) -> Event:
        from policies.push import Push

        ep = self.episode
        ep.last_refused, ep.last_collision = "", False
        t0 = time.perf_counter()
        decision = self.agent.decide(ep.observed.obs)
        ep.step_log["timings_ms"]["decide"] = (time.perf_counter() - t0) * 1e3
        ep.decision = decision
        ep.plan = None
        ep.steps += 1
        ep.step_log["decision"] = decision.to_dict()
        refused = decision.refusal()
        if refused:  # numbers that are not finite: refused as a plan is, before anything moves
            ep.step_log["refused"] = refused
            ep.last_refused = refused
            return Event.REFUSED
        if not isinstance(decision.push, Push):
            ep.step_log["invalid"] = f"{decision.primitive} invalid: {decision.push.reason}"
            return Event.INVALID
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
            ep.last_refused = plan.reason
            return Event.REFUSED
        return Event.OK

    def confirm(self) -> Event:
        if not self.opt.confirm:
            return Event.OK
        d = self.episode.decision
        # q, Ctrl-D, a terminal gone: OperatorStopped, the person's stop (_step ends the run)
        answer = ask(f"  {d.primitive} {self.report.describe(d)}: Enter = go, s = skip, q = stop > ",
                     "the confirmation prompt", self.confirm_input)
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
        try:
            result = self.session.execution.execute(ep.plan)
        except OutsideSafetyLimits as e:  # the controller's own limits: refused as a plan is, nothing moved
            ep.step_log["timings_ms"]["execute"] = (time.perf_counter() - t0) * 1e3
            ep.step_log["executed"] = False
            ep.step_log["refused"] = ep.last_refused = str(e)
            return Event.REFUSED
        ep.step_log["timings_ms"]["execute"] = (time.perf_counter() - t0) * 1e3
        ep.step_log["executed"] = True
        ep.step_log["execution"] = result
        ep.last_collision = bool(result.get("start_collision"))
        ep.guard_stops += "guard_stop" in result
        return Event.OK

    def check(self) -> Event:
        self.report.log_step(self.episode)
        status = self.session.robot_status()
        if status is not None and not status.ok:
            raise HardwareFault(f"robot not ready after the motion: {status.mode.value} {status.message}".strip())
        if self.opt.dry_run and not self.episode.last_refused:
            return self._end_episode("dry_run", "dry run: planned, not moved")
        return Event.OK

    def done(self) -> Event:
        ep = self.episode
        if ep is not None and ep.outcome in self.opt.attention_outcomes:
            self.fault_message = f"episode {ep.index + 1}: {ep.outcome}: {ep.reason}; stopped for a person to look"
            self.exit_code = EXIT_ATTENTION
            self.status = "attention"
            return Event.ATTENTION
        return Event.NEXT_EPISODE if self._next_index < len(self._indices) else Event.FINISHED

    def fault(self) -> Event:
        self.exit_code = EXIT_HARDWARE
        self.status = "fault"
        self.session.stop_robot()
        if self.episode is not None and self.episode.outcome is None:
            try:
                self._end_episode("fault", self.fault_message)
            except HardwareFault as e:  # the record itself failed (a full disk): say so, go on
                self._warn(f"tso-app: {' '.join(str(e).split())}")
        return Event.OK

    def safe_stop(self) -> None:
        """Terminal: robot stopped, record flushed. Runs once, whatever led here."""
        if self._stopped:
            return
        self._stopped = True
        with hold_signals(self._warn) as held:
            try:
                self.session.stop_robot()
            finally:
                late = held.interrupted()
                if late is not None and self.status in ("done", "stopped"):  # the first signal came now
                    self.status, self.exit_code, self.fault_message = "interrupted", late.exit_code, f"stopped by {late.name}"
                if self.record:
                    try:
                        self.record.write_summary(self.summary())
                    except HardwareFault as e:  # the last summary written stays valid
                        self._warn(f"tso-app: {' '.join(str(e).split())}")
                    self.record.close()

    def _check_depth_noise(self, level) -> None:
        """Say once an episode, when it is so, that the depth is too noisy for the features
        (policies.table_level.TableLevel.noise_problem); every such look is logged."""
        problem = level.noise_problem()
        if not problem:
            return
        ep = self.episode
        ep.step_log["visual"]["depth_noise"] = problem
        if not ep.noise_warned:
            ep.noise_warned = True
            self.say(f"  ep {ep.index + 1} warning: {problem}")

    @staticmethod
    def _warn(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    # ---- helpers ---------------------------------------------------------------------------
    def summary(self) -> dict:
        out = summarize(self.finished)
        out["status"] = self.status
        out["exit_code"] = 1 if self.status == "error" else self.exit_code
        out["run_dir"] = str(self.record.path) if self.record else None
        out["fault"] = self.fault_message
        out["devices"] = self.session.devices()  # which arm (and camera) made the record, read at connect
        # how far the nominal and the fitted kinematics were from the arm's controller at connect
        kinematics = getattr(getattr(self.session, "robot", None), "kinematics_report", None)
        if kinematics:
            out["robot_kinematics"] = kinematics
        out["trace"] = self.trace[-200:]
        return out

    def _end_episode(self, outcome: str, reason: str) -> Event:
        ep = self.episode
        ep.outcome, ep.reason = outcome, reason
        if ep.step_log and "decision" in ep.step_log and not ep.step_log.get("_logged"):
            self.report.log_step(self.episode)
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
        return _OUTCOME_EVENTS[outcome]
