"""The run's data types: what a run is asked to do (``RunOptions``), an episode under way
(``Episode``), what a run gives back (``RunResult``), and the outcomes' summary a record and
Table I both use (``summarize``)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

# Every outcome an episode can have: the outcome rule's, plus the app's own.
OUTCOMES = ("singulated", "fell", "lost", "timeout", "refused", "collision", "empty", "fault", "stopped", "dry_run")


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
    # Episode outcomes after which the run stops for a person to look (exit 4): at a real
    # robot a person wants to see why a plan was refused or the target is gone; evaluation
    # just counts them.
    attention_outcomes: tuple[str, ...] = ("lost", "refused")
    verbose: bool = True
    indices: tuple[int, ...] | None = None  # which episodes (default: 0 .. episodes-1)
    protocol: str = "tso"  # the evaluation rules (policies.outcome.PROTOCOLS)


@dataclass
class Episode:
    index: int
    seed: int
    steps: int = 0  # actions attempted (an invalid or refused one counts)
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
    last_refused: str = ""  # from the last step, for the outcome rule
    last_collision: bool = False
    last_truth: object = None  # the ground truth at the last observation (for "empty push")
    randomization: dict | None = None  # a randomised twin's draws for this episode
    guard_stops: int = 0  # pushes the arm driver's push guard ended early
    noise_warned: bool = False  # the person was told this episode's depth is too noisy

    def to_dict(self) -> dict:
        out = {
            "episode": self.index,
            "seed": self.seed,
            "actions": self.steps,
            "outcome": self.outcome,
            "reason": self.reason,
            "visual_singulated": self.visual_singulated,
            "ground_truth_singulated": self.gt_singulated,
            "ground_truth_nearest_obstacle": _distance(self.gt_nearest),
            "wall_s": round(time.perf_counter() - self.started, 3),
        }
        if self.guard_stops:
            out["guard_stops"] = self.guard_stops
        if self.randomization is not None:
            out["randomization"] = self.randomization
        return out


def _distance(d: float | None) -> float | None:
    """A distance to the nearest obstacle for the record: None when there is none (the rules
    say infinity, which JSON cannot hold)."""
    return None if d is None or not np.isfinite(d) else float(d)


@dataclass
class RunResult:
    episodes: list[dict]
    exit_code: int
    fault: str = ""
    run_dir: str | None = None
    interrupted: bool = False
    status: str = "done"

    def summary(self) -> dict:
        return summarize(self.episodes) | {"run_dir": self.run_dir, "fault": self.fault, "status": self.status}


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
