"""The calibration file as this config's cell must have it (table, camera, mount, the pass
mark), the check of the streaming camera against it, and the touch-off's planners.
"""

from __future__ import annotations

import numpy as np

from tso_app.cell.basics import make_planner
from tso_app.config import AppConfig
from tso_app.runtime.touch import SEARCH_MARGIN

__all__ = [
    "calibration_from_file", "uses_device_intrinsics", "check_camera", "touch_planners"
]


def calibration_from_file(cfg: AppConfig, path=None, *, intrinsics=None, device: bool = False):
    """The calibration file ([calibration] file, or ``path``) loaded and checked against this
    config's table, camera and mount: a ``calibration.file.LoadedCalibration`` (transforms,
    sha256, path). A file the app must not use raises BadInput (exit 2) naming the file and
    the field. ``intrinsics``: the camera's own, when a driver reports them (default: [camera]);
    ``device``: the camera's are not known yet (a D415 with [camera] intrinsics = "device"):
    ``check_camera`` compares them once it streams."""
    from calibration.file import CalibrationError, load_calibration
    from tso_app.errors import BadInput

    if path is None:
        if cfg.calibration.path is None:
            raise BadInput("no calibration file set", file=cfg.origin("calibration", "file"), field="[calibration] file")
        path = cfg.resolve_path(cfg.calibration.path)
    try:
        return load_calibration(path, nominal_T_base_table=cfg.table.T_base_table,
                                camera_intrinsics=None if device else (intrinsics or cfg.camera.config_intrinsics),
                                mount=cfg.camera.mount, pass_mark=cfg.calibration.pass_mark())
    except CalibrationError as e:
        raise BadInput(e.problem, file=e.file, field=e.field) from None


def uses_device_intrinsics(cfg: AppConfig, camera_driver: str) -> bool:
    """A real D415 (or a recording of one) with [camera] intrinsics = "device": its own
    intrinsics are used, and the calibration is checked against it once it streams."""
    return camera_driver == "realsense" and cfg.camera.intrinsics == "device"


def check_camera(calibration, camera) -> None:
    """BadInput (exit 2, one line naming both serials, or both resolutions) when ``camera``,
    streaming, is not the one the calibration file was made with. Nothing to compare for a
    calibration that is not a file, or a camera that reports neither."""
    from calibration.file import LoadedCalibration, camera_problem
    from tso_app.errors import BadInput

    intrinsics = getattr(camera, "intrinsics", None)
    if not isinstance(calibration, LoadedCalibration) or intrinsics is None:
        return
    device = getattr(camera, "device", None)
    problem = camera_problem(calibration, intrinsics, getattr(device, "serial", "") or "")
    if problem is not None:
        raise BadInput(problem.problem, file=problem.file, field=problem.field)


def touch_planners(cfg: AppConfig, T_base_table: np.ndarray, speed_scale: float, table) -> tuple:
    """(planner, touch planner) for a touch-off on the believed table ``T_base_table``: the
    first gated on it, the second on it lowered by [calibration] touch_search_mm (+
    SEARCH_MARGIN), both at ``speed_scale`` with the arm's DH ``table`` (the driver's fit)."""
    T = np.asarray(T_base_table, dtype=float)
    T_low = T.copy()
    T_low[:3, 3] -= T[:3, 2] * (cfg.calibration.touch_search_mm / 1000.0 + SEARCH_MARGIN)
    return (make_planner(cfg, T, speed_scale).with_kinematics(table),
            make_planner(cfg, T_low, speed_scale).with_kinematics(table))
