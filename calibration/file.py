"""The calibration file: a versioned JSON document, written atomically, loaded with checks.

Layout (format_version 1)::

    {"format": "tso-app camera calibration", "format_version": 1,
     "created": "2025-01-31T12:00:00+00:00", "source": "twin" | "real cell",
     "mount": "wrist" | "fixed",
     "camera": {"serial", "width", "height", "fx", "fy", "cx", "cy", "distortion": [k1, k2, p1, p2, k3]},
     "T_flange_camera": 4x4 (wrist) | "T_base_camera": 4x4 (fixed),
     "T_base_table": 4x4, "T_base_table_board": 4x4 (before the depth-plane correction),
     "method": {...}, "board": {...}, "table_plane": {...} | null,
     "residuals": {"px", "mm", "deg"}  (RMS over the poses used),
     "poses": [{"index", "label", "used", "corners", "pnp_px", "residual_px", "residual_mm",
                "residual_deg", "note", "T_base_flange", "T_camera_board", "corner_ids",
                "corners_px" (u0, v0, u1, v1, ...)}]}

4x4 matrices are nested lists, rows first, metres. ``write_calibration`` never silently
replaces a file: an existing one is kept as ``<stem>.<time>.bak<suffix>`` beside it.
``load_calibration`` refuses a file the app must not run with, raising ``CalibrationError``
whose ``file`` and ``field`` say where (``line()``: "FILE: FIELD: PROBLEM").
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from calibration.transforms import is_rigid, nearest_rotation, pose_difference
from hardware.types import Intrinsics

FORMAT = "tso-app camera calibration"
FORMAT_VERSION = 1
MOUNTS = ("wrist", "fixed")
# A rotation read from a file may be this far from orthonormal (|R^T R - I|, entry-wise): the
# app writes full precision, a person editing the file rounds to ~5 digits.
_ROTATION_TOL = 1e-4


class CalibrationError(Exception):
    """A calibration file we refuse. ``str()`` is the problem (one line); ``file`` / ``field``
    say where (``field`` may be None)."""

    def __init__(self, problem: str, file: str | Path | None = None, field: str | None = None):
        self.problem = " ".join(str(problem).split())
        self.file = None if file is None else str(file)
        self.field = field
        super().__init__(self.problem)

    def __str__(self) -> str:
        return self.problem

    def line(self) -> str:
        """FILE: FIELD: PROBLEM, for printing on its own."""
        return ": ".join(p for p in (self.file, self.field, self.problem) if p)


@dataclass(frozen=True)
class Limits:
    """What a loaded file may differ from the cell by."""

    max_wrist_distance: float = 0.3  # m, wrist camera origin from the flange origin
    max_table_offset: float = 0.05  # m, table origin from the nominal one
    max_table_angle_deg: float = 5.0  # table orientation from the nominal one
    max_intrinsics_rel: float = 0.02  # fx, fy, cx, cy relative to the camera's


@dataclass(frozen=True)
class PassMark:
    """How good a calibration must be ([calibration] max_residual_*, max_table_correction_mm):
    the RMS residuals over the poses used, and how far the depth-plane fit moved the board's
    table (mm)."""

    px: float
    mm: float
    deg: float
    table_correction_mm: float

    def problems(self, px: float, mm: float, deg: float, correction_mm: float | None) -> list[tuple[str, str]]:
        """(field, reason) for each value past its limit (a non-finite one is past it)."""
        out = []
        for field, v, limit, unit, key in (("residuals.px", px, self.px, "px", "max_residual_px"),
                                           ("residuals.mm", mm, self.mm, "mm", "max_residual_mm"),
                                           ("residuals.deg", deg, self.deg, "deg", "max_residual_deg"),
                                           ("table_plane.correction_mm", correction_mm, self.table_correction_mm, "mm",
                                            "max_table_correction_mm")):
            if v is None:
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v <= limit):
                what = "the depth plane moved the board's table by" if field.startswith("table") else "RMS residual"
                out.append((field, f"{what} {v:.4g} {unit}, past the pass mark of {limit:g} {unit} ([calibration] "
                                   f"{key})"))
        return out


@dataclass(frozen=True, eq=False)
class LoadedCalibration:
    """A validated calibration file. Has the attributes the app's perception reads
    (``T_base_table``, ``T_flange_camera``, ``T_base_camera``), plus where it came from."""

    path: Path
    sha256: str
    mount: str
    T_base_table: np.ndarray
    T_flange_camera: np.ndarray | None
    T_base_camera: np.ndarray | None
    intrinsics: Intrinsics
    distortion: np.ndarray
    serial: str
    created: str
    document: dict = field(repr=False)

    @property
    def source(self) -> str:
        return f"calibration file {self.path}"

    def to_dict(self) -> dict:
        """For the run record: the transforms, the file and its sha256."""
        return {
            "source": self.source, "file": str(self.path), "sha256": self.sha256, "mount": self.mount,
            "created": self.created, "T_base_table": self.T_base_table.tolist(),
            "T_flange_camera": None if self.T_flange_camera is None else self.T_flange_camera.tolist(),
            "T_base_camera": None if self.T_base_camera is None else self.T_base_camera.tolist(),
        }


# --------------------------------------------------------------------------- writing


def _matrix(T: np.ndarray | None) -> list | None:
    return None if T is None else [[float(v) for v in row] for row in np.asarray(T, float)]


def _num(v: float, digits: int = 4) -> float | None:
    return None if v is None or not math.isfinite(v) else round(float(v), digits)


def calibration_document(result, *, serial: str, board, source: str, created: datetime | None = None,
                         poses_T_base_flange: list[np.ndarray] | None = None, extra: dict | None = None) -> dict:
    """The JSON document of a ``calibration.solve.CalibrationResult``."""
    created = created or datetime.now(timezone.utc)
    K = result.intrinsics
    plane = result.plane
    dp, dr = result.plane_correction()
    poses = []
    for p in result.poses:
        entry = {"index": p.index, "label": p.label, "used": p.used, "corners": p.corners, "pnp_px": _num(p.pnp_px),
                 "residual_px": _num(p.residual_px), "residual_mm": _num(p.residual_mm),
                 "residual_deg": _num(p.residual_deg), "note": p.note}
        if poses_T_base_flange is not None:
            entry["T_base_flange"] = _matrix(poses_T_base_flange[p.index])
        obs = result.observations[p.index]
        if obs is not None:  # enough to solve again offline, without the images
            entry["T_camera_board"] = _matrix(obs.T_camera_board)
            entry["corner_ids"] = [int(i) for i in obs.corner_ids]
            entry["corners_px"] = [round(float(v), 3) for v in obs.image_points.ravel()]
        poses.append(entry)
    doc = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "created": created.isoformat(timespec="seconds"),
        "source": source, "mount": result.mount,
        "camera": {"serial": serial, "width": K.width, "height": K.height, "fx": K.fx, "fy": K.fy, "cx": K.cx,
                   "cy": K.cy, "distortion": [float(v) for v in result.distortion]},
        "T_flange_camera" if result.mount == "wrist" else "T_base_camera": _matrix(result.T_mount),
        "T_base_table": _matrix(result.T_base_table),
        "T_base_table_board": _matrix(result.T_base_table_board),
        "method": result.method,
        "board": board.to_dict(),
        "table_plane": None if plane is None else {
            "normal_base": [float(v) for v in plane.normal], "d_m": float(plane.d), "points": plane.points,
            "inliers": plane.inliers, "rms_mm": _num(plane.rms * 1000), "correction_mm": _num(dp * 1000),
            "correction_deg": _num(math.degrees(dr))},
        "residuals": {"px": _num(result.rms("residual_px")), "mm": _num(result.rms("residual_mm")),
                      "deg": _num(result.rms("residual_deg")), "poses_used": result.poses_used,
                      "poses": len(result.poses)},
        "poses": poses,
        "notes": list(result.notes),
    }
    if extra:
        doc.update(extra)
    return doc


def dumps(document: dict) -> str:
    """JSON with two-space indents, but each list of plain numbers on one line, so a 4x4
    matrix reads as four rows."""

    def fmt(v, indent: str) -> str:
        inner = indent + "  "
        if isinstance(v, dict):
            if not v:
                return "{}"
            items = [f"{inner}{json.dumps(str(k))}: {fmt(x, inner)}" for k, x in v.items()]
            return "{\n" + ",\n".join(items) + "\n" + indent + "}"
        if isinstance(v, list):
            if all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
                return json.dumps(v, allow_nan=False)
            if not v:
                return "[]"
            return "[\n" + ",\n".join(inner + fmt(x, inner) for x in v) + "\n" + indent + "]"
        return json.dumps(v, allow_nan=False)

    return fmt(document, "")


def backup_path(path: Path, now: datetime | None = None) -> Path:
    """A free name beside ``path`` for keeping its current contents."""
    stamp = (now or datetime.now()).strftime("%Y%m%d-%H%M%S")
    for k in range(1000):
        tail = "" if k == 0 else f"-{k}"
        candidate = path.with_name(f"{path.stem}.{stamp}{tail}.bak{path.suffix}")
        if not candidate.exists():
            return candidate
    raise FileExistsError(f"{path}: no free backup name")


def write_calibration(path: str | Path, document: dict) -> Path | None:
    """Write the document atomically (a temporary file in the same folder, then a rename), so
    a reader never sees half a file. An existing file is first kept under ``backup_path``;
    returns that backup's path (None if there was no file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = dumps(document) + "\n"
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        backup = None
        if path.exists():
            backup = backup_path(path)
            try:
                os.link(path, backup)  # the old contents keep a name while the new file moves in
            except OSError:
                shutil.copy2(path, backup)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return backup


# --------------------------------------------------------------------------- loading


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _read_matrix(doc: dict, key: str, file: str) -> np.ndarray:
    if key not in doc or doc[key] is None:
        raise CalibrationError("missing", file, key)
    raw = doc[key]
    ok = isinstance(raw, list) and len(raw) == 4 and all(
        isinstance(r, list) and len(r) == 4 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in r)
        for r in raw)
    if not ok:
        raise CalibrationError("must be a 4x4 array of numbers (rows first)", file, key)
    T = np.array(raw, dtype=float)
    problem = is_rigid(T, tol=_ROTATION_TOL)
    if problem:
        raise CalibrationError(problem, file, key)
    T[:3, :3] = nearest_rotation(T[:3, :3])  # exact from here on (a hand-edited file is rounded)
    T[3] = (0.0, 0.0, 0.0, 1.0)
    return T


def _read_number(section: dict, key: str, file: str, prefix: str) -> float:
    v = section.get(key)
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        raise CalibrationError("missing or not a number", file, f"{prefix}{key}")
    if not math.isfinite(v):
        raise CalibrationError("must be finite", file, f"{prefix}{key}")
    return float(v)


def _intrinsics_problem(file_k: Intrinsics, camera_k: Intrinsics, lim: Limits, file: str) -> "CalibrationError | None":
    if (file_k.width, file_k.height) != (camera_k.width, camera_k.height):
        return CalibrationError(f"made at {file_k.width}x{file_k.height}, the camera streams {camera_k.width}x"
                                f"{camera_k.height}: calibrate at this resolution, or set [camera] width/height to the "
                                f"file's", file, "camera.width")
    for k in ("fx", "fy", "cx", "cy"):
        ref, v = float(getattr(camera_k, k)), float(getattr(file_k, k))
        rel = abs(v - ref) / max(abs(ref), 1e-9)
        if rel > lim.max_intrinsics_rel:
            return CalibrationError(f"{v:.2f} px is {rel:.1%} from the camera's {ref:.2f} px "
                                    f"(limit {lim.max_intrinsics_rel:.0%}): a calibration of another camera", file,
                                    f"camera.{k}")
    return None


def _twin_serial(serial: str) -> bool:
    return serial.startswith("twin")


def camera_problem(calibration: LoadedCalibration, intrinsics: Intrinsics, serial: str,
                   limits: Limits | None = None) -> "CalibrationError | None":
    """Why the camera streaming now (its colour ``intrinsics`` and ``serial``, as it reports
    them) is not the one ``calibration`` was made with, or None: another serial (both named;
    the twin's cameras are one family, "twin..."), another resolution (both named), or
    intrinsics more than ``max_intrinsics_rel`` from the file's. A serial either side left
    empty is not compared."""
    file = str(calibration.path)
    ours, theirs = str(calibration.serial or ""), str(serial or "")
    if ours and theirs and ours != theirs and not (_twin_serial(ours) and _twin_serial(theirs)):
        return CalibrationError(f"made with camera {ours}, but camera {theirs} is connected: calibrate this camera "
                                f"(tso-app calibrate), or connect the one calibrated", file, "camera.serial")
    return _intrinsics_problem(calibration.intrinsics, intrinsics, limits or Limits(), file)


def load_calibration(path: str | Path, *, nominal_T_base_table: np.ndarray, camera_intrinsics: Intrinsics | None,
                     mount: str, limits: Limits | None = None, pass_mark: PassMark | None = None) -> LoadedCalibration:
    """Read and check a calibration file against the cell it is for.

    Refused (``CalibrationError``): a missing or unreadable file, invalid JSON, an unknown
    format or version, a mount other than ``mount``, a matrix that is not 4x4, has non-finite
    entries or a non-orthonormal rotation, a wrist camera more than ``max_wrist_distance``
    from the flange, a table more than ``max_table_offset`` / ``max_table_angle_deg`` from
    ``nominal_T_base_table`` (what the safety box is drawn around), intrinsics of another
    image size or more than ``max_intrinsics_rel`` from ``camera_intrinsics`` (None: the camera
    is not known yet; ``camera_problem`` compares it once it streams), recorded residuals or
    a table correction past ``pass_mark`` (when given).
    """
    lim = limits or Limits()
    path = Path(path)
    file = str(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise CalibrationError("calibration file not found (run tso-app calibrate)", file) from None
    except IsADirectoryError:
        raise CalibrationError("is a folder; expected a calibration JSON file", file) from None
    except OSError as e:
        raise CalibrationError(f"cannot read the calibration file: {e.strerror or e}", file) from None
    try:
        doc = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise CalibrationError(f"not UTF-8 text (bad byte at offset {e.start})", file) from None
    except json.JSONDecodeError as e:
        raise CalibrationError(f"not valid JSON: {e.msg} (line {e.lineno}, column {e.colno})", file) from None
    if not isinstance(doc, dict):
        raise CalibrationError("must be a JSON object", file)
    if doc.get("format") != FORMAT:
        raise CalibrationError(f"must be {FORMAT!r}, got {doc.get('format')!r}", file, "format")
    if doc.get("format_version") != FORMAT_VERSION:
        raise CalibrationError(f"unsupported version {doc.get('format_version')!r}; this app reads {FORMAT_VERSION}",
                               file, "format_version")
    file_mount = doc.get("mount")
    if file_mount not in MOUNTS:
        raise CalibrationError(f"must be one of {', '.join(MOUNTS)}, got {file_mount!r}", file, "mount")
    if file_mount != mount:
        raise CalibrationError(f"the file is for a {file_mount} camera, the config's camera is {mount}", file, "mount")

    cam = doc.get("camera")
    if not isinstance(cam, dict):
        raise CalibrationError("missing or not an object", file, "camera")
    values = {k: _read_number(cam, k, file, "camera.") for k in ("width", "height", "fx", "fy", "cx", "cy")}
    dist = cam.get("distortion", [])
    if not (isinstance(dist, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in dist)):
        raise CalibrationError("must be an array of numbers", file, "camera.distortion")
    if not all(math.isfinite(v) for v in dist):
        raise CalibrationError("must be finite", file, "camera.distortion")
    intr = Intrinsics(int(values["width"]), int(values["height"]), values["fx"], values["fy"], values["cx"], values["cy"])
    if camera_intrinsics is not None:
        problem = _intrinsics_problem(intr, camera_intrinsics, lim, file)
        if problem is not None:
            raise problem

    T_flange_camera = T_base_camera = None
    if mount == "wrist":
        T_flange_camera = _read_matrix(doc, "T_flange_camera", file)
        d = float(np.linalg.norm(T_flange_camera[:3, 3]))
        if d > lim.max_wrist_distance:
            raise CalibrationError(f"the camera is {d:.3f} m from the flange (limit {lim.max_wrist_distance} m)",
                                   file, "T_flange_camera")
    else:
        T_base_camera = _read_matrix(doc, "T_base_camera", file)
    T_base_table = _read_matrix(doc, "T_base_table", file)
    dp, dr = pose_difference(T_base_table, np.asarray(nominal_T_base_table, float))
    if dp > lim.max_table_offset or math.degrees(dr) > lim.max_table_angle_deg:
        raise CalibrationError(
            f"the table is {dp * 100:.1f} cm / {math.degrees(dr):.1f} deg from the config's [table] pose (limits "
            f"{lim.max_table_offset * 100:.0f} cm / {lim.max_table_angle_deg:.0f} deg; the safety box is drawn "
            "around that pose): fix [table] or recalibrate", file, "T_base_table")
    if pass_mark is not None:
        res = doc.get("residuals")
        if not isinstance(res, dict):
            raise CalibrationError("missing or not an object (the calibration's residuals)", file, "residuals")
        plane = doc.get("table_plane")
        correction = plane.get("correction_mm") if isinstance(plane, dict) else None
        values = [res.get(k) for k in ("px", "mm", "deg")]
        for k, v in zip(("px", "mm", "deg"), values):
            if not isinstance(v, (int, float)) or isinstance(v, bool):
                raise CalibrationError("missing or not a number", file, f"residuals.{k}")
        if correction is not None and (not isinstance(correction, (int, float)) or isinstance(correction, bool)):
            raise CalibrationError("not a number", file, "table_plane.correction_mm")
        problems = pass_mark.problems(*values, correction)
        if problems:
            raise CalibrationError(problems[0][1] + ": calibrate again", file, problems[0][0])

    return LoadedCalibration(path.resolve(), _sha256(raw), mount, T_base_table, T_flange_camera, T_base_camera, intr,
                             np.array(dist, dtype=float), str(cam.get("serial", "")), str(doc.get("created", "")),
                             doc)
