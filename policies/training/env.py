"""The singulation episode on the twin in fingertip mode, as training sees it.

One step: a Push (or an Invalid, which moves nothing) goes through the same check as the
app's fingertip mode (``policies.push.push_problems``: inside the workspace box, not below the
table) to the FingertipPusher; the episode's end is ``policies.outcome.episode_outcome``, the
rule the app uses, judged by ground truth. The reward (REFERENCE.md "Learning"): +1
singulated, -1 for any failure (fell, lost, collision at the push start, refused, fault), -0.1 if the
push made the clutter around the target sparser, -0.25 otherwise. An episode ends on success,
on a failure, or after ``max_steps`` (a time limit: not terminal for bootstrapping).

The push goes to an *executor* and the look comes from a *sensor*, both given by the caller
where the default (the floating finger; the exact top view or the episode's camera) is not
wanted: tso_app.cell.training gives the UR5e twin's arm and wrist camera, as the app's arm mode
runs them. A hardware fault there (a protective stop, a depth fault) ends the episode as a
failure ("fault", -1), as it ends an app episode.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hardware.errors import HardwareFault
from hardware.sim.fingertip import FingertipPusher
from policies.full_state import clutter_measure, full_state_from_twin
from policies.mask import TargetNotVisible
from policies.outcome import StepFacts, episode_outcome
from policies.push import Push, push_problems
from policies.twin_sensing import TwinCameraSensor, TwinTopViewSensor

R_SINGULATED = 1.0
R_FAIL = -1.0
R_SPARSER = -0.1
R_OTHER = -0.25
SPARSER_TOL = 1e-3  # m of clutter measure


@dataclass(frozen=True, kw_only=True)
class EpisodeSettings:
    """What a training episode is built with (from the config's [episode], [motion], [sim]
    and [safety], in tso_app.commands.train). ``camera``: observe through this twin camera
    (hardware.sim.camera.TwinCameraSettings; a randomised twin's rendered, noisy view) at the
    believed pose ``camera_pose`` (T_table_camera, 16 values row-major) instead of the exact
    top view (None)."""

    env: str
    max_steps: int
    settle_time: float
    push_speed: float
    force_limit: float
    workspace_min: tuple[float, float, float]
    workspace_max: tuple[float, float, float]
    camera: object | None = None
    camera_pose: tuple[float, ...] | None = None


@dataclass
class StepResult:
    obs: object | None  # the next Observation (None when the episode ended without one)
    full_state: np.ndarray | None
    reward: float
    done: bool  # the episode is over
    terminal: bool  # over by success or failure (no bootstrap); False for the time limit
    info: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Executed:
    """What became of one push: hit something at its start, refused (why, or ""), or ended in
    a hardware fault (what the driver said, or "")."""

    start_collision: bool = False
    refused: str = ""
    fault: str = ""


class FingertipExecutor:
    """The floating finger, after the arm-free gate (inside the workspace box, not below the table)."""

    def __init__(self, twin, spec, settings: EpisodeSettings):
        self.spec = spec
        self.settings = settings
        self.pusher = FingertipPusher(twin, push_speed=settings.push_speed, settle_time=settings.settle_time,
                                      force_limit=settings.force_limit)

    def begin(self) -> None:
        """Called after each new scene (the finger needs nothing)."""

    def push(self, push: Push) -> Executed:
        problems = push_problems(push, self.settings.workspace_min, self.settings.workspace_max,
                                 self.spec.fingertip_radius)
        if problems:
            return Executed(refused="; ".join(problems))
        return Executed(start_collision=self.pusher.execute(push.segments).start_collision)


class SingulationEnv:
    def __init__(self, twin, spec, settings: EpisodeSettings, *, executor=None, sensor=None):
        self.twin = twin
        self.spec = spec
        self.settings = settings
        self.env = settings.env
        self.max_steps = settings.max_steps
        if sensor is not None:
            self.sensor = sensor  # observe() -> Observation, raising TargetNotVisible
        elif settings.camera is not None:
            self.sensor = TwinCameraSensor(twin, spec, settings.camera, np.reshape(settings.camera_pose, (4, 4)))
        else:
            self.sensor = TwinTopViewSensor(twin, spec)
        self.executor = executor if executor is not None else FingertipExecutor(twin, spec, settings)
        self.steps = 0
        self._clutter = 0.0

    def _measure(self) -> float:
        return clutter_measure(self.twin.ground_truth(self.spec.d_sing).obstacle_distances)

    def reset(self, seed: int):
        """(obs, full_state) of scene ``seed``; raises TargetNotVisible if the target is hidden."""
        self.twin.new_scene(self.env, int(seed))
        self.executor.begin()
        self.steps = 0
        obs = self.sensor.observe()
        self._clutter = self._measure()
        return obs, full_state_from_twin(self.twin, self.spec)

    def step(self, push) -> StepResult:
        self.steps += 1
        info: dict = {"singulated": False, "fell": False, "collision": False, "invalid": False, "refused": "",
                      "hidden": False, "fault": "", "outcome": None}
        collision, refused = False, ""
        if isinstance(push, Push):
            try:
                done = self.executor.push(push)
            except HardwareFault as e:  # a protective stop mid-push: the episode ends there
                done = Executed(fault=" ".join(str(e).split()))
            if done.fault:
                info["fault"], info["outcome"] = done.fault, "fault"
                return StepResult(None, None, R_FAIL, True, True, info)
            collision, refused = done.start_collision, done.refused
        else:  # an Invalid: nothing moves
            info["invalid"] = True
        gt = self.twin.ground_truth(self.spec.d_sing)
        obs = None
        if not (collision or refused or gt.target_fell):
            try:
                obs = self.sensor.observe()
            except TargetNotVisible:
                pass
            except HardwareFault as e:  # the camera's (a depth fault)
                info["fault"], info["outcome"] = " ".join(str(e).split()), "fault"
                return StepResult(None, None, R_FAIL, True, True, info)
        facts = StepFacts(actions=self.steps, max_steps=self.max_steps, start_collision=collision, refused=refused,
                          target_visible=obs is not None, fell=gt.target_fell,
                          singulated_ground_truth=gt.singulated)
        end = episode_outcome(facts, "ground_truth")
        info["outcome"] = end.outcome if end else None
        info["collision"] = collision
        info["refused"] = refused
        info["fell"] = end is not None and end.outcome == "fell"
        info["hidden"] = end is not None and end.outcome == "lost"
        if end is not None and end.outcome == "singulated":
            info["singulated"] = True
            return StepResult(obs, full_state_from_twin(self.twin, self.spec), R_SINGULATED, True, True, info)
        if end is not None and end.outcome != "timeout":
            return StepResult(None, None, R_FAIL, True, True, info)
        fs = full_state_from_twin(self.twin, self.spec)
        clutter = clutter_measure(gt.obstacle_distances)
        reward = R_SPARSER if clutter < self._clutter - SPARSER_TOL else R_OTHER
        self._clutter = clutter
        return StepResult(obs, fs, reward, end is not None, False, info)
