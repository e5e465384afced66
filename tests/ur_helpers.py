"""Helpers of the UR5e driver and UR emulator tests: simple joint trajectories, a small IK on
the nominal DH chain, and waiting for the emulator's state to reach the client."""

from __future__ import annotations

import time

import numpy as np

from hardware.types import JointTrajectory
from hardware.ur5e.dh import fk_dh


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
