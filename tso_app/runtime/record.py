"""Run records: one folder per run, written and flushed step by step.

Layout::

    runs/20261213-041500-run/
        config.toml          the config used (resolved, no comments)
        calibration.json     the camera-to-table calibration used
        steps.jsonl          one JSON line per step (appended and flushed as it happens)
        episodes.jsonl       one JSON line per finished episode
        summary.json         rewritten after every episode; final once the run ends
        .summary-reserve     room kept on the disk for the last summary.json (removed at the end)
        episode_000/
            step_00_rgb.png, step_00_depth.png, step_00_heightmap.png,
            step_00_V_push_target.png, step_00_V_push_obstacle.png, step_00_push.png,
            step_00.json     decision (with scores / Q-values), plan or refusal, timings
            step_00_trajectory.npz   the planned joint trajectory (times, positions, segments)
            step_00_retreat.npz      a push the push guard ended: the lift off and move home run instead
            step_03_rgb.png, step_03_depth.png   a look that lost the target (no features: only the camera's images)
            episode.gif      the episode's push drawings, one frame per step

An existing folder is never reused: a clash gets a numeric suffix. Nothing already written is
overwritten except summary.json, which the record itself owns.

Every file is written atomically (to a temporary name, flushed, then renamed), and the two
.jsonl files are appended line by line with the line taken back if the write fails, so a full
disk or a crash leaves valid JSON behind, never a half-written file. A write that fails raises
``RecordWriteError``: the run stops safely (the robot first) and exits 3 with one line. So that
the summary itself survives a full disk, the record keeps SUMMARY_RESERVE bytes of the disk in
``.summary-reserve`` from its start; a summary that cannot be written gives that room back and
is written again.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from hardware.errors import HardwareFault
from hardware.liveness import check_in
from tso_app.errors import BadInput


class RecordWriteError(HardwareFault):
    """The run record could not be written (disk full, folder gone, ...): the run stops
    safely rather than move the robot without a record."""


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


class NotFiniteError(ValueError):
    """A number that is not finite reached a JSON record (a bug: JSON has no NaN, and what
    reads the record would not read it)."""


def dumps(obj, **kwargs) -> str:
    """JSON text of ``obj`` (numpy values as Python's); a NaN or an infinity anywhere is a
    NotFiniteError naming where it is, never a bare NaN in the file."""
    try:
        return json.dumps(obj, **({"default": _json_default} | kwargs), allow_nan=False)
    except ValueError:
        where = _not_finite_at(obj, "")
        if where is None:
            raise
        raise NotFiniteError(f"record: {where[0] or 'the value'} = {where[1]} is not a finite number; "
                             "records hold finite numbers only") from None


def _not_finite_at(obj, path: str):
    """(path, value) of the first number in ``obj`` that is not finite, or None."""
    if isinstance(obj, np.ndarray):
        obj = obj.tolist()
    if isinstance(obj, (float, np.floating)):
        return None if np.isfinite(obj) else (path, float(obj))
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, (list, tuple)) else ()
    for k, v in items:
        found = _not_finite_at(v, f"{path}.{k}" if isinstance(k, str) else f"{path}[{k}]")
        if found is not None:
            return found[0].lstrip("."), found[1]
    return None


def _out_dir_problem(path: Path) -> str:
    """Why ``path`` cannot be a new record / output folder ("" if it can)."""
    from tso_app.runtime.outputs import output_problem

    return output_problem(path, folder=True)


def _make_dir(path: Path, *, exist_ok: bool, field: str | None = None) -> None:
    problem = _out_dir_problem(path)
    if problem:
        raise BadInput(problem, file=path, field=field)
    try:
        path.mkdir(parents=True, exist_ok=exist_ok)
        probe = path / ".tso-app-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except FileExistsError:
        raise
    except OSError as e:
        raise BadInput(f"cannot write here: {e.strerror or e}", file=path, field=field) from None


def new_run_dir(root: Path, kind: str) -> Path:
    """A fresh folder under root; never an existing one."""
    root = Path(root)
    if root.exists() and not root.is_dir():
        raise BadInput("exists and is not a folder; choose another [run] data_dir", file=root)
    _make_dir(root, exist_ok=True, field="[run] data_dir")
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for i in range(1000):
        path = root / (f"{stamp}-{kind}" + (f"-{i}" if i else ""))
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
        except OSError as e:
            raise BadInput(f"cannot create the run folder: {e.strerror or e}", file=path) from None
    raise BadInput("too many runs started in the same second", file=root)


# The first file of a claimed --out folder, made exclusively: of two commands given the same
# new or empty folder at once, the second finds it taken (exit 2), however close their starts.
CLAIM_FILE = ".tso-app-out"


def claim_out_dir(path: Path, field: str = "--out") -> Path:
    """A user-named output folder: created if absent, refused if it already holds files, is
    not a folder, cannot be written, or another command has just claimed it (one line, exit 2)."""
    path = Path(path)
    problem = _out_dir_problem(path)
    if problem:
        raise BadInput(problem, file=path, field=field)
    taken = BadInput("already exists and is not empty (another command's output, or one running now); refusing to "
                     "overwrite it (choose a new --out)", file=path, field=field)
    try:
        if path.exists() and any(path.iterdir()):
            raise taken
    except OSError as e:
        raise BadInput(f"cannot read the folder: {e.strerror or e}", file=path, field=field) from None
    _make_dir(path, exist_ok=True, field=field)
    try:
        with open(path / CLAIM_FILE, "x") as f:
            f.write(f"{os.getpid()}\n")
    except FileExistsError:
        raise taken from None
    except OSError as e:
        raise BadInput(f"cannot write here: {e.strerror or e}", file=path, field=field) from None
    return path


def _write_file(f, data: bytes) -> None:
    check_in()  # a run writes a dozen files a step, each fsync'd: on a busy disk that adds up
    f.write(data)
    f.flush()
    os.fsync(f.fileno())


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename (all or nothing)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as f:
            _write_file(f, data)
        os.replace(tmp, path)
    except OSError as e:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise RecordWriteError(f"run record: cannot write {path}: {e.strerror or e}") from None


class _JsonLines:
    """An append-only .jsonl file whose every line is whole: a failed write is taken back."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.f = open(path, "ab")

    def append(self, line: str) -> None:
        data = (line + "\n").encode()
        at = self.f.tell()
        try:
            _write_file(self.f, data)
        except OSError as e:
            try:
                self.f.truncate(at)
                self.f.seek(at)
            except OSError:
                pass
            raise RecordWriteError(f"run record: cannot append to {self.path}: {e.strerror or e}") from None

    def close(self) -> None:
        if not self.f.closed:
            try:
                self.f.close()
            except OSError:
                pass


SUMMARY_RESERVE = 1 << 20  # bytes: several times the largest summary (200 trace lines, the episodes' counts)


class RunRecord:
    def __init__(self, path: Path, save_images: bool = True, save_animation: bool = True):
        self.path = Path(path)
        self.save_images = save_images
        self.save_animation = save_animation
        self._reserve = self.path / ".summary-reserve"
        try:
            self._steps = _JsonLines(self.path / "steps.jsonl")
            self._episodes = _JsonLines(self.path / "episodes.jsonl")
            with open(self._reserve, "xb") as f:  # real blocks (not a sparse file): written out
                _write_file(f, bytes(SUMMARY_RESERVE))
        except OSError as e:
            raise BadInput(f"cannot write the run record: {e.strerror or e}", file=self.path) from None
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
        atomic_write(p, text.encode())
        return p

    def write_json(self, name: str, obj) -> Path:
        return self.write_text(name, _pretty(obj))

    def image(self, rel: str, img: np.ndarray) -> None:
        if not self.save_images:
            return
        import io

        from PIL import Image

        p = self._new_file(rel)
        buf = io.BytesIO()
        Image.fromarray(img).save(buf, format="PNG")
        atomic_write(p, buf.getvalue())

    def arrays(self, rel: str, **arrays) -> None:
        import io

        p = self._new_file(rel)
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        atomic_write(p, buf.getvalue())

    # ---- episodes and steps -------------------------------------------------------------------
    def begin_episode(self, index: int, info: dict) -> None:
        self.episode_dir = self.path / f"episode_{index:03d}"
        try:
            self.episode_dir.mkdir()
        except OSError as e:
            raise RecordWriteError(f"run record: cannot create {self.episode_dir}: {e.strerror or e}") from None
        self._frames = []
        atomic_write(self.episode_dir / "episode.json", _pretty(info).encode())

    def step_file(self, step: int, suffix: str) -> str:
        assert self.episode_dir is not None
        return str(self.episode_dir.relative_to(self.path) / f"step_{step:02d}_{suffix}")

    def add_frame(self, img: np.ndarray) -> None:
        if self.save_animation:
            self._frames.append(img)

    def log_step(self, entry: dict) -> None:
        self._steps.append(dumps(entry))
        if self.episode_dir is not None:
            atomic_write(self.episode_dir / f"step_{entry['step']:02d}.json", _pretty(entry).encode())

    def end_episode(self, entry: dict) -> None:
        self._episodes.append(dumps(entry))
        if self.save_animation and self._frames and self.episode_dir is not None:
            import io

            from PIL import Image

            frames = [Image.fromarray(f) for f in self._frames]
            buf = io.BytesIO()
            frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:], duration=900, loop=0)
            atomic_write(self.episode_dir / "episode.gif", buf.getvalue())
        self._frames = []

    def write_summary(self, summary: dict) -> None:
        data = _pretty(summary).encode()
        try:
            atomic_write(self.path / "summary.json", data)
        except RecordWriteError:
            if not self._release_reserve():
                raise
            atomic_write(self.path / "summary.json", data)  # into the room the reserve gave back

    def _release_reserve(self) -> bool:
        try:
            self._reserve.unlink()
            return True
        except OSError:
            return False

    def close(self) -> None:
        self._steps.close()
        self._episodes.close()
        self._release_reserve()


def _pretty(obj) -> str:
    return json.dumps(json.loads(dumps(obj)), indent=2, allow_nan=False)
