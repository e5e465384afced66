"""Helpers of the UR5e driver and UR emulator tests: simple joint trajectories, a small IK on
the nominal DH chain, and waiting for the emulator's state to reach the client."""

from __future__ import annotations

import ctypes
import socket
import time

import numpy as np

from hardware.sim.ur_controller.settings import CONTROL_PERIOD_S
from hardware.types import JointTrajectory
from hardware.ur5e.dh import fk_dh


def keep_forever(obj) -> None:
    """Never free this ur-rtde object of the test's own process (one extra reference, never
    released): its C++ destructor would disconnect again, sleeping 0.5 s with the GIL held."""
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))


def listening(host: str, port: int) -> bool:
    """Something accepts connections on host:port."""
    try:
        socket.create_connection((host, port), timeout=0.5).close()
    except OSError:
        return False
    return True


def smooth_move(q0, q1, duration: float, label: str = "transfer", n: int = 101) -> JointTrajectory:
    """Rest to rest from q0 to q1 (a half-cosine in time)."""
    t = np.linspace(0.0, duration, n)
    s = 0.5 - 0.5 * np.cos(np.pi * t / duration)
    return JointTrajectory(t, np.asarray(q0) + np.outer(s, np.asarray(q1) - np.asarray(q0)), [label] * n)


def fingertip(q, rod: float) -> np.ndarray:
    T = fk_dh(q)
    return T[:3, 3] + rod * T[:3, 2]


def ik_fingertip(q_seed, p_target, R_target, rod: float) -> np.ndarray:
    """Joints putting the fingertip at p_target with the flange at R_target (damped least
    squares on the nominal DH chain, short steps so it stays on the seed's branch)."""
    q_seed = np.asarray(q_seed, dtype=float)
    q = q_seed.copy()

    def err(q):
        T = fk_dh(q)
        dp = p_target - (T[:3, 3] + rod * T[:3, 2])
        Re = R_target @ T[:3, :3].T
        dr = 0.5 * np.array([Re[2, 1] - Re[1, 2], Re[0, 2] - Re[2, 0], Re[1, 0] - Re[0, 1]])
        return np.concatenate([dp, dr])

    for _ in range(200):
        e = err(q)
        if np.linalg.norm(e) < 1e-10:
            break
        J = np.column_stack([(err(q + h) - e) / -1e-6 for h in np.eye(6) * 1e-6])
        dq = np.linalg.solve(J.T @ J + 1e-6 * np.eye(6), J.T @ e)
        q = q + dq * min(1.0, 0.2 / float(np.max(np.abs(dq))))
    assert np.linalg.norm(err(q)) < 1e-6 and np.max(np.abs(q - q_seed)) < np.pi
    return q


def descent(cfg, depth: float, xy=(0.12, -0.12), start_height: float = 0.03, duration: float = 2.0):
    """(q at the start, trajectory): the fingertip centre from ``start_height`` above the table
    straight down to ``depth`` below its surface, at a table point away from the default box,
    with the flange held as at the home pose."""
    rod = cfg.robot.tool_rod_length
    T_bt = cfg.table.T_base_table
    q_home = cfg.robot.home_joints
    R = fk_dh(q_home)[:3, :3]
    points = [T_bt[:3, :3] @ np.array([*xy, z]) + T_bt[:3, 3] for z in np.linspace(start_height, -depth, 41)]
    qs = [ik_fingertip(q_home, points[0], R, rod)]
    for p in points[1:]:
        qs.append(ik_fingertip(qs[-1], p, R, rod))
    qs = np.array(qs)
    t = np.linspace(0.0, duration, 201)
    s = (0.5 - 0.5 * np.cos(np.pi * t / duration)) * (len(qs) - 1)
    P = np.column_stack([np.interp(s, np.arange(len(qs)), qs[:, j]) for j in range(6)])
    return qs[0], JointTrajectory(t, P, ["descend"] * len(t))


def wait_for(condition, timeout: float = 1.0) -> None:
    """Until condition() holds: what the side channel changes reaches an RTDE client in the
    next data package (2 ms), not at once."""
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out waiting for the controller state"
        time.sleep(0.005)


# ---- judging real-time behaviour in controller time (the emulator's cycle log) -------------
# A cycle is "regular" when it and the REGULAR_WINDOW cycles before it each took exactly one
# new RTDE input package: the servo reference then moved one stream point per cycle, as it
# does on a quiet machine. A cycle that took none or several (either process was late) gives
# the reference a pause or a jump, and the servos' answer to it is a few cycles of larger
# error that says nothing about how well they follow.
REGULAR_WINDOW = 3


class CycleLog:
    """The emulator's control cycles (``SideChannel.log``) as arrays."""

    def __init__(self, raw: dict):
        self.time = np.asarray(raw["time"], dtype=float)
        self.command = np.asarray(raw["command"], dtype=int)
        self.target = np.asarray(raw["target"], dtype=float).reshape(-1, 6)
        self.reference = np.asarray(raw["reference"], dtype=float).reshape(-1, 6)
        self.joints = np.asarray(raw["joints"], dtype=float).reshape(-1, 6)
        packages = np.asarray(raw["packages"], dtype=int)
        self.new_packages = np.diff(packages, prepend=packages[:1])  # taken in each cycle
        self.tcp_force = np.asarray(raw["tcp_force"], dtype=float)  # N, as the cycle's data package says
        self.contact_force = np.asarray(raw["contact_force"], dtype=float)  # N, the worst robot contact
        self.safety_mode = np.asarray(raw["safety_mode"], dtype=int)
        self.speed_slider = np.asarray(raw["speed_slider"], dtype=float)
        self.running = np.asarray(raw["running"], dtype=bool)  # the program runs after the cycle
        self.wall_s = np.asarray(raw["wall_s"], dtype=float)  # wall time since the cycle before

    @classmethod
    def since(cls, emu, t0: float) -> "CycleLog":
        """The cycles after controller time t0 (the one before is read too, so that the first
        one's count of packages taken is known)."""
        log = cls(emu.side.log(t0 - 1.5 * CONTROL_PERIOD_S))
        keep = log.time > t0
        for name in ("time", "command", "target", "reference", "joints", "new_packages", "tcp_force", "contact_force",
                     "safety_mode", "speed_slider", "running", "wall_s"):
            setattr(log, name, getattr(log, name)[keep])
        return log

    def first(self, command: int, after: float = -1.0) -> int:
        """Index of the first cycle after controller time ``after`` that took ``command``."""
        idx = np.nonzero((self.command == command) & (self.time > after))[0]
        assert len(idx), f"the controller never took command {command} after t = {after:.3f} s"
        return int(idx[0])

    def regular(self, window: int = REGULAR_WINDOW, most: int = 1, least: int = 1) -> np.ndarray:
        """Cycles that, with the ``window`` before each, took between ``least`` and ``most``
        input packages each (the defaults: exactly one, a quiet machine's pace)."""
        irregular = (self.new_packages < least) | (self.new_packages > most)
        bad = np.zeros(len(irregular), dtype=bool)
        for k in range(window + 1):
            bad[k:] |= irregular[:len(irregular) - k]
        bad[:window] = True
        return ~bad

    def calm(self, window: int = REGULAR_WINDOW) -> np.ndarray:
        """Cycles not just after a burst (a cycle that took three packages or more: the reference
        jumped, and the jolt reaches every joint for a few cycles)."""
        return self.regular(window, most=2, least=0)

    def tracking_error(self, cycles: np.ndarray) -> np.ndarray:
        """rad, per cycle: the measured joints against what the servos were commanded in that
        same cycle (the worst joint)."""
        return np.max(np.abs(self.joints[cycles] - self.reference[cycles]), axis=1)


def path_error(joints: np.ndarray, path: np.ndarray) -> np.ndarray:
    """rad, per row of ``joints``: how far it is from the polyline through the points of
    ``path`` (the worst joint, at the nearest point of the polyline). Where the arm is along
    the path moves with the stream's timing; how far off it it is does not."""
    a, d = path[:-1], np.diff(path, axis=0)
    dd = np.maximum(np.einsum("ij,ij->i", d, d), 1e-30)
    out = np.empty(len(joints))
    for i, q in enumerate(joints):
        s = np.clip(np.einsum("ij,ij->i", q - a, d) / dd, 0.0, 1.0)
        out[i] = np.min(np.max(np.abs(a + s[:, None] * d - q), axis=1))
    return out


def stream_indices(points: np.ndarray, expected: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """For each of ``points`` in turn, the index of the first row of ``expected`` at or after
    the previous point's that it equals (to ``tol`` rad): the points are the stream's, in its
    order. An AssertionError names the first point that is not."""
    idx, j0 = [], 0
    for i, p in enumerate(points):
        d = np.max(np.abs(expected[j0:] - p), axis=1)
        hits = np.nonzero(d < tol)[0]
        assert len(hits), (f"target {i} ({np.round(p, 5).tolist()}) is no point of the stream at or after point {j0} "
                           f"(nearest {d.min():.2e} rad off)")
        j0 += int(hits[0])
        idx.append(j0)
    return np.asarray(idx)


def stream_taken(log: CycleLog, points: np.ndarray, servo_code: int = 11, to_the_end: bool = True,
                 tol: float = 1e-9) -> np.ndarray:
    """The servo stream as the controller took it, checked: the targets of its servoj cycles
    are ``points`` in their order, from the first, and a cycle moves on by no more points
    than it took input packages (a point is skipped only where a later one overwrote it in
    the same cycle: the host was late, not the sender); with ``to_the_end`` the last point
    is reached. Returns, per servoj cycle, the index of its target in ``points`` (within a run
    of equal points, the latest the packages allow)."""
    servo = np.nonzero(log.command == servo_code)[0]
    assert len(servo), "the controller took no servoj command"
    idx, j, last = np.empty(len(servo), dtype=int), -1, len(points) - 1
    for i, (target, m) in enumerate(zip(log.target[servo], log.new_packages[servo])):
        lo, hi = max(j, 0), min(j + m if m > 0 else j, last)
        d = np.max(np.abs(points[lo:hi + 1] - target), axis=1) if hi >= lo else np.empty(0)
        hits = np.nonzero(d < tol)[0]
        if not len(hits):
            anywhere = np.nonzero(np.max(np.abs(points - target), axis=1) < tol)[0]
            where = (f"point {anywhere[anywhere >= lo][0] if np.any(anywhere >= lo) else anywhere[0]} of the stream"
                     if len(anywhere) else "no point of the stream")
            raise AssertionError(f"servoj cycle {i} (t = {log.time[servo[i]]:.3f} s) took {where} after point {j}, "
                                 f"with {m} input package(s): points were left out, reordered or changed")
        j = lo + int(hits[-1])
        idx[i] = j
    if to_the_end:
        assert np.max(np.abs(points[j] - points[-1])) < tol, f"the stream ended at point {j} of {len(points)}"
    return idx


def clock_slack(state: dict, period: float = 0.002) -> float:
    """s: how far the controller time an interval shows can be from its wall time on a loaded
    host (from the emulator's state after it): the loop's worst lateness at either end (it
    falls behind, then runs cycles back to back to catch up), the lag it gave up catching up
    on, and a cycle at either end."""
    return 2.0 * state["worst_lateness_s"] + state["dropped_s"] + 2.0 * period
