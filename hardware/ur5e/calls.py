"""The driver's composite ur-rtde calls, run inside the ur-rtde process (``hardware.ur5e.child``).

Each function takes the child's ``Objects`` (the library and the three ur-rtde objects it made)
first, then what the driver sends. The constructors keep their objects here and return nothing
(a ur-rtde object never leaves the child); the driver then reaches them by name through
``hardware.ur5e.link.Link.remote``. ``read`` is the one pass over everything the driver watches
each servo cycle: adding a field is one line in ``ControllerState`` and one here.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from hardware.errors import RobotDisconnected
from hardware.ur5e.codes import RuntimeState


class ControllerState(NamedTuple):
    """One reading of the controller (through the receive and control interfaces)."""

    receive_connected: bool
    control_connected: bool
    timestamp: float
    q: np.ndarray
    qd: np.ndarray
    tcp_force: np.ndarray  # [Fx, Fy, Fz, Tx, Ty, Tz], base frame
    safety_mode: int
    robot_mode: int
    protective_stop: bool
    emergency_stop: bool
    runtime_state: int
    speed_scaling: float  # getSpeedScalingCombined: the speed slider times the controller's own slowing

    @property
    def force(self) -> float:
        return float(np.linalg.norm(self.tcp_force[:3]))

    @property
    def program_running(self) -> bool:
        return self.runtime_state == RuntimeState.PLAYING


def vec(value: Any, n: int, what: str) -> np.ndarray:
    """A library vector, checked: n finite numbers."""
    try:
        v = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise RobotDisconnected(f"UR5e: {what} returned {value!r}, not {n} numbers") from None
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise RobotDisconnected(f"UR5e: {what} returned {value!r}, not {n} finite numbers")
    return v


class Objects:
    """The child's ur-rtde objects. One replaced (a new control interface) is kept, never
    freed: its C++ destructor would disconnect again, sleeping 0.5 s; the child exits with
    os._exit, so no destructor runs."""

    def __init__(self, lib):
        self.lib = lib
        self.dash = self.recv = self.ctrl = None
        self.t_prev = None  # the last servo cycle's initPeriod
        self.retired: list = []

    def set(self, name: str, obj) -> None:
        old = getattr(self, name)
        if old is not None:
            self.retired.append(old)
        setattr(self, name, obj)


def open_dashboard(objs: Objects, host: str, timeout_ms: int) -> None:
    dash = objs.lib.dashboard_client.DashboardClient(host)
    objs.set("dash", dash)
    dash.connect(timeout_ms)
    if not dash.isConnected():
        raise RuntimeError("the dashboard client did not connect")


def open_receive(objs: Objects, host: str, frequency: float, variables: list[str]) -> None:
    objs.set("recv", objs.lib.rtde_receive.RTDEReceiveInterface(host, frequency, variables))


def open_control(objs: Objects, host: str, frequency: float) -> None:
    """Uploads and starts ur-rtde's control script."""
    objs.set("ctrl", objs.lib.rtde_control.RTDEControlInterface(host, frequency))


def read(objs: Objects) -> ControllerState:
    """Every value the driver watches, in one pass."""
    r, c = objs.recv, objs.ctrl
    return ControllerState(
        receive_connected=bool(r.isConnected()),
        control_connected=bool(c.isConnected()) if c is not None else False,
        timestamp=float(r.getTimestamp()),
        q=vec(r.getActualQ(), 6, "getActualQ"),
        qd=vec(r.getActualQd(), 6, "getActualQd"),
        tcp_force=vec(r.getActualTCPForce(), 6, "getActualTCPForce"),
        safety_mode=int(r.getSafetyMode()),
        robot_mode=int(r.getRobotMode()),
        protective_stop=bool(r.isProtectiveStopped()),
        emergency_stop=bool(r.isEmergencyStopped()),
        runtime_state=int(r.getRuntimeState()),
        speed_scaling=float(r.getSpeedScalingCombined()),
    )


def cycle(objs: Objects, q: list[float], first: bool, period: float, lookahead: float, gain: float):
    """One servo cycle: wait out the last period (unless ``first``), send one servo point, read
    the state. (servoJ's result, or False if not sent, and the reading.)"""
    c = objs.ctrl
    if not first and objs.t_prev is not None:
        c.waitPeriod(objs.t_prev)
    objs.t_prev = c.initPeriod()
    # Never send on a link that is down: ur-rtde then reconnects inside servoJ while its
    # receive thread is tearing the old connection down, a race that crashed the process
    # now and then in the dropped-connection test (a segfault). The reading shows the lost
    # link, and the driver's cycle check raises for it.
    if not (c.isConnected() and objs.recv.isConnected()):
        return False, read(objs)
    return c.servoJ(q, 0.0, 0.0, period, lookahead, gain), read(objs)


def close_all(objs: Objects) -> None:
    """Disconnect every object, one after the other (disconnects side by side crashed ur-rtde
    now and then), the control interface first."""
    for obj in (objs.ctrl, objs.recv, objs.dash):
        if obj is None:
            continue
        try:
            obj.disconnect()
        except Exception:  # noqa: BLE001 - closing a link that may already be gone
            pass
