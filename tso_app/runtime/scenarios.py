"""Where the next scene comes from: the twin's seeded generators, or a person at the real
table. The App asks its session for the next episode's scene; the session asks its
``ScenarioSource``, so the same state machine runs evaluations and real-cell sessions.
"""

from __future__ import annotations

import sys
from typing import Callable, Protocol

from tso_app.errors import OperatorStopped
from tso_app.runtime.prompt import ask as ask_operator

__all__ = ["OperatorStopped", "OperatorScenarios", "ScenarioSource", "TwinScenarios"]


class ScenarioSource(Protocol):
    def next_scene(self, env: str, seed: int, index: int, total: int) -> dict:
        """Set up the next episode's scene; returns what the run record keeps about it."""

    def ground_truth(self, d_sing: float):
        """hardware.sim.ground_truth.GroundTruth of the current scene, or None when nobody
        knows it (the real cell)."""


class TwinScenarios:
    """Scene ``seed`` of generator ``env`` (hardware.sim.scenes), loaded into the twin."""

    def __init__(self, twin, explain: Callable[[Exception], Exception | None] | None = None) -> None:
        self.twin = twin
        # explain(SceneGenerationError): the BadInput naming the setting that refused every
        # scene (tso_app.cell.scene_generation_input), or None to let the error through.
        self.explain = explain

    def next_scene(self, env: str, seed: int, index: int, total: int) -> dict:
        from hardware.sim.scenes import SceneGenerationError

        try:
            scene = self.twin.new_scene(env, seed)
        except SceneGenerationError as e:
            bad = self.explain(e) if self.explain is not None else None
            if bad is None:
                raise
            raise bad from e
        info = {"scene": {"env": scene.env, "seed": scene.seed, "objects": len(scene.objects),
                          "walls": self.twin.settings.cell.walls, **scene.info}}
        drawn = self.twin.draw_record()
        if drawn is not None:  # a randomised twin: what this episode drew, to re-run it by its seed
            info["randomization"] = drawn
        return info

    def ground_truth(self, d_sing: float):
        if self.twin.scene is None:
            return None
        return self.twin.ground_truth(d_sing)


class OperatorScenarios:
    """The real cell: a person resets the table (the target among the clutter) and presses
    Enter. ``q``, Ctrl-D (end of input) or a terminal gone (tso_app.runtime.prompt) stops the run
    before the next episode."""

    def __init__(self, ask: Callable[[str], str] | None = None, out=None) -> None:
        self.ask = ask
        self.out = out or sys.stderr

    def next_scene(self, env: str, seed: int, index: int, total: int) -> dict:
        prompt = (f"episode {index + 1}/{total}: reset the table (the target among the clutter, "
                  "the arm's path clear), then press Enter (q = stop) > ")
        ask_operator(prompt, "the table-reset prompt", self.ask)
        return {"scene": {"env": "real", "set_by": "operator", "label": env}}

    def ground_truth(self, d_sing: float):
        return None
