"""The arm's own kinematics: a DH model fitted to the controller's forward kinematics.

Every UR5e carries a factory calibration (``hardware.ur5e.dh.DHDeltas``) that its controller
uses for its own forward kinematics, and that can move the tool by millimetres from where the
nominal DH table puts it. RTDE does not hand the calibration out, but the controller answers
``get_forward_kin(q, tcp)`` for any joints, with no motion. So the driver asks it at a spread
of joint configurations (``FIT_CONFIGURATIONS``) and fits the 24 deltas to its answers by
Gauss-Newton with minimum-norm steps: joints 2-4 are parallel, so some deltas trade off
against each other, and the fit takes the smallest deltas that explain the answers. It is
judged by how well its forward kinematics agrees with the controller's at other
configurations (``CHECK_CONFIGURATIONS``), not by which deltas it found.

A fit is stored with the robot's serial number (``save_fit`` / ``load_fit``) and reused while
the serial is the same and it still agrees with the controller.

Pure numpy; the controller is a callable ``(q, tcp_offset) -> [x, y, z, rx, ry, rz]``.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from hardware.ur5e.dh import UR5E_DH, DHDeltas, DHLink, calibrated_table, fk_dh
from hardware.ur5e.pose import pose_to_matrix, rotvec

FIT_CONFIGURATIONS = 24
CHECK_CONFIGURATIONS = 12
# Rotation residuals are weighted as positions at this lever arm (m per rad): an orientation
# error of 1 mrad counts as 0.1 mm.
ROTATION_WEIGHT_M = 0.1
MAX_ITERATIONS = 20
FIT_FILE_VERSION = 1
# A fitted delta past these is not a calibration but a wrong model (or wrong answers).
MAX_LENGTH_DELTA_M = 0.02
MAX_ANGLE_DELTA_RAD = math.radians(3.0)

ControllerFK = Callable[[np.ndarray, np.ndarray], np.ndarray]


def spread_configurations(n: int, seed: int) -> np.ndarray:
    """``n`` joint vectors (rad) spread over the arm's range: every joint in [-pi, pi], the
    elbow kept off its stretched singularity (it is only ever asked, never moved to)."""
    rng = np.random.default_rng(seed)
    qs = rng.uniform(-math.pi, math.pi, size=(n, 6))
    qs[:, 2] = np.sign(qs[:, 2]) * rng.uniform(0.3, 2.8, size=n)
    return qs


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(position mm, rotation deg) between two 4x4 poses."""
    dp = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])) * 1000.0
    R = T_a[:3, :3].T @ T_b[:3, :3]
    angle = math.degrees(math.acos(float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))
    return dp, angle


@dataclass(frozen=True)
class KinematicsFit:
    """A DH model fitted to one arm's controller, and how well it agrees with it."""

    serial: str  # the robot's serial number the fit belongs to
    deltas: DHDeltas
    fit_error_mm: float  # largest position error over the fit's configurations
    check_error_mm: float  # largest position error over the check configurations (the judge)
    check_error_deg: float  # largest rotation error there
    nominal_error_mm: float  # the nominal table's largest position error over the same check set
    tcp_offset: tuple[float, ...]  # the TCP it was fitted and checked at
    fitted_at: str = ""

    @property
    def table(self) -> tuple[DHLink, ...]:
        return calibrated_table(self.deltas, UR5E_DH)

    def to_dict(self) -> dict:
        return {"version": FIT_FILE_VERSION, "serial": self.serial,
                "deltas": {"a_m": list(self.deltas.a), "d_m": list(self.deltas.d),
                           "alpha_rad": list(self.deltas.alpha), "theta_rad": list(self.deltas.theta)},
                "fit_error_mm": self.fit_error_mm, "check_error_mm": self.check_error_mm,
                "check_error_deg": self.check_error_deg, "nominal_error_mm": self.nominal_error_mm,
                "tcp_offset": list(self.tcp_offset), "fitted_at": self.fitted_at,
                "fit_configurations": FIT_CONFIGURATIONS, "check_configurations": CHECK_CONFIGURATIONS}

    @classmethod
    def from_dict(cls, d: dict) -> "KinematicsFit":
        if not isinstance(d, dict) or d.get("version") != FIT_FILE_VERSION:
            raise ValueError(f"not a version {FIT_FILE_VERSION} kinematics fit")
        dd = d["deltas"]
        deltas = DHDeltas(tuple(dd["a_m"]), tuple(dd["d_m"]), tuple(dd["alpha_rad"]), tuple(dd["theta_rad"])).check()
        if not _plausible(deltas):
            raise ValueError("its deltas are beyond any factory calibration")
        numbers = [float(d[k]) for k in ("fit_error_mm", "check_error_mm", "check_error_deg", "nominal_error_mm")]
        tcp = tuple(float(v) for v in d["tcp_offset"])
        if not all(math.isfinite(v) and v >= 0 for v in numbers) or len(tcp) != 6 or \
                not all(math.isfinite(v) for v in tcp):
            raise ValueError("its errors or TCP offset are not finite")
        if not isinstance(d["serial"], str) or not d["serial"]:
            raise ValueError("it names no serial number")
        return cls(d["serial"], deltas, *numbers, tcp, str(d.get("fitted_at", "")))


def _plausible(deltas: DHDeltas) -> bool:
    lengths = np.abs(np.array([*deltas.a, *deltas.d]))
    angles = np.abs(np.array([*deltas.alpha, *deltas.theta]))
    return bool(np.all(lengths <= MAX_LENGTH_DELTA_M) and np.all(angles <= MAX_ANGLE_DELTA_RAD))


def _model_poses(x: np.ndarray, qs: np.ndarray, T_tcp: np.ndarray) -> list[np.ndarray]:
    table = calibrated_table(DHDeltas.from_vector(x), UR5E_DH)
    return [fk_dh(q, table) @ T_tcp for q in qs]


def _residuals(x: np.ndarray, qs: np.ndarray, targets: list[np.ndarray], T_tcp: np.ndarray) -> np.ndarray:
    out = []
    for T, T_target in zip(_model_poses(x, qs, T_tcp), targets):
        out.append(T[:3, 3] - T_target[:3, 3])
        out.append(ROTATION_WEIGHT_M * rotvec(T_target[:3, :3].T @ T[:3, :3]))
    return np.concatenate(out)


def fit_deltas(qs: np.ndarray, targets: list[np.ndarray], T_tcp: np.ndarray) -> DHDeltas:
    """The smallest DH deltas whose forward kinematics (times ``T_tcp``) best matches the
    controller's poses ``targets`` (4x4) at joints ``qs``: Gauss-Newton from zero, each step
    the minimum-norm least-squares one (the unidentifiable combinations stay at zero)."""
    x = np.zeros(24)
    r = _residuals(x, qs, targets, T_tcp)
    for _ in range(MAX_ITERATIONS):
        J = np.empty((r.size, 24))
        for k in range(24):
            h = 1e-7
            xp = x.copy()
            xp[k] += h
            J[:, k] = (_residuals(xp, qs, targets, T_tcp) - r) / h
        step = np.linalg.lstsq(J, -r, rcond=1e-8)[0]
        x_new = x + step
        r_new = _residuals(x_new, qs, targets, T_tcp)
        if float(r_new @ r_new) > float(r @ r):
            break
        x, r = x_new, r_new
        if float(np.abs(step).max()) < 1e-12:
            break
    return DHDeltas.from_vector(x)


def worst_error(table: tuple[DHLink, ...], qs: np.ndarray, targets: list[np.ndarray],
                T_tcp: np.ndarray) -> tuple[float, float]:
    """(mm, deg): the largest position and rotation errors of ``table`` against ``targets``."""
    worst_mm = worst_deg = 0.0
    for q, T_target in zip(qs, targets):
        mm, deg = pose_error(fk_dh(q, table) @ T_tcp, T_target)
        worst_mm, worst_deg = max(worst_mm, mm), max(worst_deg, deg)
    return worst_mm, worst_deg


def ask_controller(controller_fk: ControllerFK, qs: np.ndarray, tcp_offset) -> list[np.ndarray]:
    """The controller's TCP pose (4x4) at each joint vector of ``qs``."""
    tcp = np.asarray(tcp_offset, dtype=float)
    out = []
    for q in qs:
        pose = np.asarray(controller_fk(np.asarray(q, dtype=float), tcp), dtype=float).reshape(-1)
        if pose.shape != (6,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"the controller's forward kinematics answered {pose.tolist()!r} for joints "
                             f"{np.round(q, 4).tolist()}: not a pose")
        out.append(pose_to_matrix(pose))
    return out


def fit_kinematics(controller_fk: ControllerFK, serial: str, tcp_offset, *, seed: int = 0) -> KinematicsFit:
    """Ask the controller's forward kinematics at FIT_CONFIGURATIONS spread configurations,
    fit the deltas, and judge them at CHECK_CONFIGURATIONS others (no motion)."""
    T_tcp = pose_to_matrix(np.asarray(tcp_offset, dtype=float))
    q_fit = spread_configurations(FIT_CONFIGURATIONS, seed)
    q_check = spread_configurations(CHECK_CONFIGURATIONS, seed + 1)
    fit_targets = ask_controller(controller_fk, q_fit, tcp_offset)
    check_targets = ask_controller(controller_fk, q_check, tcp_offset)
    deltas = fit_deltas(q_fit, fit_targets, T_tcp)
    if not _plausible(deltas):  # no calibration is this large: keep the nominal table and let the check judge
        deltas = DHDeltas()
    table = calibrated_table(deltas, UR5E_DH)
    fit_mm, _ = worst_error(table, q_fit, fit_targets, T_tcp)
    check_mm, check_deg = worst_error(table, q_check, check_targets, T_tcp)
    nominal_mm, _ = worst_error(UR5E_DH, q_check, check_targets, T_tcp)
    return KinematicsFit(serial, deltas, fit_mm, check_mm, check_deg, nominal_mm,
                         tuple(float(v) for v in np.asarray(tcp_offset, dtype=float)),
                         time.strftime("%Y-%m-%dT%H:%M:%S%z"))


def recheck(fit: KinematicsFit, controller_fk: ControllerFK, tcp_offset, *, seed: int = 0) -> KinematicsFit:
    """A stored fit judged again against the controller at the check configurations: the
    same fit with this controller's errors."""
    T_tcp = pose_to_matrix(np.asarray(tcp_offset, dtype=float))
    q_check = spread_configurations(CHECK_CONFIGURATIONS, seed + 1)
    targets = ask_controller(controller_fk, q_check, tcp_offset)
    check_mm, check_deg = worst_error(fit.table, q_check, targets, T_tcp)
    nominal_mm, _ = worst_error(UR5E_DH, q_check, targets, T_tcp)
    return KinematicsFit(fit.serial, fit.deltas, fit.fit_error_mm, check_mm, check_deg, nominal_mm,
                         tuple(float(v) for v in np.asarray(tcp_offset, dtype=float)), fit.fitted_at)


def fit_path(folder: Path, serial: str) -> Path:
    """Where the fit of the arm with this serial number lives in ``folder``."""
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in serial) or "unknown"
    return Path(folder) / f"ur5e-{safe}.json"


def load_fit(folder: Path, serial: str) -> KinematicsFit | None:
    """The stored fit for this serial, or None (none stored, or unreadable: it is fitted
    again, and the unreadable file is kept beside the new one)."""
    path = fit_path(folder, serial)
    try:
        fit = KinematicsFit.from_dict(json.loads(path.read_text()))
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return fit if fit.serial == serial else None


def save_fit(folder: Path, fit: KinematicsFit) -> tuple[Path, Path | None]:
    """Write the fit to ``fit_path``; a file already there is kept as ``<name>.<time>.bak``
    first (the arm was recalibrated, or the file was damaged). Returns (path, backup)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = fit_path(folder, fit.serial)
    backup = None
    if path.exists() or path.is_symlink():
        backup = path.with_name(f"{path.name}.{time.strftime('%Y%m%d-%H%M%S')}.bak")
        n = 1
        while backup.exists():
            backup = path.with_name(f"{path.name}.{time.strftime('%Y%m%d-%H%M%S')}-{n}.bak")
            n += 1
        os.replace(path, backup)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(fit.to_dict(), indent=2) + "\n")
    os.replace(tmp, path)
    return path, backup
