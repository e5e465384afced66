"""Run records: one folder per run, written and flushed step by step.

Layout::

    runs/20261213-041500-run/
        config.toml          the config used (resolved, no comments)
        calibration.json     the camera-to-table calibration used
        steps.jsonl          one JSON line per step (appended and flushed as it happens)
        episodes.jsonl       one JSON line per finished episode
        summary.json         rewritten after every episode; final once the run ends
        episode_000/
            step_00_rgb.png, step_00_depth.png, step_00_heightmap.png,
            step_00_V_push_target.png, step_00_V_push_obstacle.png, step_00_push.png,
            step_00.json     decision (with scores / Q-values), plan or refusal, timings
            step_00_trajectory.npz   the planned joint trajectory (times, positions, segments)
            episode.gif      the episode's push drawings, one frame per step

An existing folder is never reused: a clash gets a numeric suffix. Nothing already written is
overwritten except summary.json, which the record itself owns.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from tso_app.errors import BadInput


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def dumps(obj) -> str:
    return json.dumps(obj, default=_json_default)


def new_run_dir(root: Path, kind: str) -> Path:
    """A fresh folder under root; never an existing one."""
    root = Path(root)
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise BadInput(f"cannot create the run folder: {e.strerror}", file=root) from None
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for i in range(1000):
        path = root / (f"{stamp}-{kind}" + (f"-{i}" if i else ""))
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
    raise BadInput("too many runs started in the same second", file=root)


def claim_out_dir(path: Path) -> Path:
    """A user-named output folder: created if absent, refused if it already holds files."""
    path = Path(path)
    if path.exists() and any(path.iterdir()):
        raise BadInput("already exists and is not empty; refusing to overwrite it (choose a new --out)", file=path)
    path.mkdir(parents=True, exist_ok=True)
    return path


class RunRecord:
    def __init__(self, path: Path, save_images: bool = True, save_animation: bool = True):
        self.path = Path(path)
        self.save_images = save_images
        self.save_animation = save_animation
        self._steps = open(self.path / "steps.jsonl", "a", buffering=1)
        self._episodes = open(self.path / "episodes.jsonl", "a", buffering=1)
        self._frames: list[np.ndarray] = []
        self.episode_dir: Path | None = None

    # ---- files that must not exist yet -----------------------------------------------------
    def _new_file(self, name: str | Path) -> Path:
        p = self.path / name
        if p.exists():
            raise FileExistsError(f"run record: {p} exists; records never overwrite")
        return p

    def write_text(self, name: str, text: str) -> Path:
        p = self._new_file(name)
        p.write_text(text)
        return p

    def write_json(self, name: str, obj) -> Path:
        return self.write_text(name, json.dumps(json.loads(dumps(obj)), indent=2))

    def image(self, rel: str, img: np.ndarray) -> None:
        if not self.save_images:
            return
        from PIL import Image

        Image.fromarray(img).save(self._new_file(rel))

    def arrays(self, rel: str, **arrays) -> None:
        np.savez_compressed(self._new_file(rel), **arrays)

    # ---- episodes and steps -------------------------------------------------------------------
    def begin_episode(self, index: int, info: dict) -> None:
        self.episode_dir = self.path / f"episode_{index:03d}"
        self.episode_dir.mkdir()
        self._frames = []
        (self.episode_dir / "episode.json").write_text(json.dumps(json.loads(dumps(info)), indent=2))

    def step_file(self, step: int, suffix: str) -> str:
        assert self.episode_dir is not None
        return str(self.episode_dir.relative_to(self.path) / f"step_{step:02d}_{suffix}")

    def add_frame(self, img: np.ndarray) -> None:
        if self.save_animation:
            self._frames.append(img)

    def log_step(self, entry: dict) -> None:
        self._steps.write(dumps(entry) + "\n")
        self._steps.flush()
        os.fsync(self._steps.fileno())
        if self.episode_dir is not None:
            name = f"step_{entry['step']:02d}.json"
            (self.episode_dir / name).write_text(json.dumps(json.loads(dumps(entry)), indent=2))

    def end_episode(self, entry: dict) -> None:
        self._episodes.write(dumps(entry) + "\n")
        self._episodes.flush()
        os.fsync(self._episodes.fileno())
        if self.save_animation and self._frames and self.episode_dir is not None:
            from PIL import Image

            frames = [Image.fromarray(f) for f in self._frames]
            frames[0].save(self.episode_dir / "episode.gif", save_all=True, append_images=frames[1:],
                           duration=900, loop=0)
        self._frames = []

    def write_summary(self, summary: dict) -> None:
        tmp = self.path / "summary.json.tmp"
        tmp.write_text(json.dumps(json.loads(dumps(summary)), indent=2))
        os.replace(tmp, self.path / "summary.json")

    def close(self) -> None:
        for f in (self._steps, self._episodes):
            if not f.closed:
                f.flush()
                f.close()
