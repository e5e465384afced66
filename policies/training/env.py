"""The singulation episode on the twin in fingertip mode, as training sees it.

One step: a Push (or an Invalid) goes to the FingertipPusher; the ground truth decides the
reward (REFERENCE.md "Learning"): +1 singulated, -1 target fell or finger collision at the push
start, -0.1 if the push made the clutter around the target sparser, -0.25 otherwise. An episode
ends on success, on a failure, or after ``max_steps`` (a time limit: not terminal for
bootstrapping). A target the sensor no longer sees (covered, flipped) ends the episode as a
failure.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hardware.sim.fingertip import FingertipPusher
from policies.full_state import clutter_measure, full_state_from_twin
from policies.mask import TargetNotVisible
from policies.push import Push
from policies.twin_sensing import TwinTopViewSensor

R_SINGULATED = 1.0
R_FAIL = -1.0
R_SPARSER = -0.1
R_OTHER = -0.25
SPARSER_TOL = 1e-3  # m of clutter measure


@dataclass
class StepResult:
    obs: object | None  # the next Observation (None when the episode ended without one)
    full_state: np.ndarray | None
    reward: float
    done: bool  # the episode is over
    terminal: bool  # over by success or failure (no bootstrap); False for the time limit
    info: dict = field(default_factory=dict)


class SingulationEnv:
    def __init__(self, twin, spec, env: str = "env1", max_steps: int = 15, settle_time: float = 0.5,
                 push_speed: float = 0.1, force_limit: float = 12.0):
        self.twin = twin
        self.spec = spec
        self.env = env
        self.max_steps = max_steps
        self.sensor = TwinTopViewSensor(twin, spec)
        self.pusher = FingertipPusher(twin, push_speed=push_speed, settle_time=settle_time,
                                      force_limit=force_limit)
        self.steps = 0
        self._clutter = 0.0

    def _measure(self) -> float:
        return clutter_measure(self.twin.ground_truth(self.spec.d_sing).obstacle_distances)

    def reset(self, seed: int):
        """(obs, full_state) of scene ``seed``; raises TargetNotVisible if the target is hidden."""
        self.twin.new_scene(self.env, int(seed))
        self.steps = 0
        obs = self.sensor.observe()
        self._clutter = self._measure()
        return obs, full_state_from_twin(self.twin, self.spec)

    def step(self, push) -> StepResult:
        self.steps += 1
        timeout = self.steps >= self.max_steps
        info: dict = {"singulated": False, "fell": False, "collision": False, "invalid": False}
        if isinstance(push, Push):
            res = self.pusher.execute(push.segments)
            if res.start_collision:
                info["collision"] = True
                return StepResult(None, None, R_FAIL, True, True, info)
        else:  # an Invalid: nothing moves
            info["invalid"] = True
        gt = self.twin.ground_truth(self.spec.d_sing)
        if gt.target_fell:
            info["fell"] = True
            return StepResult(None, None, R_FAIL, True, True, info)
        try:
            obs = self.sensor.observe()
        except TargetNotVisible:
            info["hidden"] = True
            return StepResult(None, None, R_FAIL, True, True, info)
        fs = full_state_from_twin(self.twin, self.spec)
        if gt.singulated:
            info["singulated"] = True
            return StepResult(obs, fs, R_SINGULATED, True, True, info)
        clutter = clutter_measure(gt.obstacle_distances)
        reward = R_SPARSER if clutter < self._clutter - SPARSER_TOL else R_OTHER
        self._clutter = clutter
        return StepResult(obs, fs, reward, timeout, False, info)
