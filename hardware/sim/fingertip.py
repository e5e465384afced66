"""Fingertip mode: the paper's floating finger executing push paths, with no arm.

The finger is placed at the start of each contact path (a collision there is reported, as in
the paper, where it ends the episode), then driven along the path at the push speed by stiff
position actuators, so objects move by real contact physics. A push stops early when the
finger presses on a wall or the table harder than the force limit (12 N in the paper).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from hardware.sim.world import FINGER_PARK_HEIGHT, TwinWorld


@dataclass
class FingertipResult:
    start_collision: bool = False
    stopped_by_force: bool = False
    max_force: float = 0.0  # N, largest total contact force on the finger during the push
    tracked: list[np.ndarray] = field(default_factory=list)  # measured fingertip path (table frame)
    sim_time: float = 0.0


class FingertipPusher:
    def __init__(self, source, push_speed: float = 0.1, settle_time: float = 0.5, force_limit: float = 12.0,
                 record_every: int = 5):
        self._source = source
        self.push_speed = push_speed
        self.settle_time = settle_time
        self.force_limit = force_limit
        self.record_every = record_every
        self._force = np.zeros(6)

    @property
    def world(self) -> TwinWorld:
        return getattr(self._source, "world", self._source)

    def _set_finger(self, p_table: np.ndarray, hold: bool = True) -> None:
        w = self.world
        p = w.T_base_table[:3, :3] @ p_table + w.T_base_table[:3, 3]
        q = p - w.finger_body_pos0
        w.data.qpos[w.finger_qadr] = q
        w.data.qvel[w.finger_dadr] = 0.0
        w.data.ctrl[:3] = q
        mujoco.mj_forward(w.model, w.data)

    def finger_position(self) -> np.ndarray:
        w = self.world
        b = w.model.geom_bodyid[w.fingertip_geom]
        return w.T_table_base[:3, :3] @ w.data.xpos[b] + w.T_table_base[:3, 3]

    def _finger_force(self) -> float:
        """Total normal force on the finger (N). Pushing a free 50 g box takes a fraction of
        a newton, so a large force means the finger is blocked: by the table, a wall, or a
        box jammed against a wall."""
        w = self.world
        m, d = w.model, w.data
        f = 0.0
        for i in range(d.ncon):
            c = d.contact[i]
            if w.fingertip_geom in (c.geom1, c.geom2):
                mujoco.mj_contactForce(m, d, i, self._force)
                f += abs(self._force[0])
        return f

    def execute(self, segments) -> FingertipResult:
        w = self.world
        dt = w.model.opt.timestep
        res = FingertipResult()
        t_sim = 0.0
        for seg in segments:
            seg = np.asarray(seg, dtype=float)
            self._set_finger(seg[0])
            if w.data.ncon and any(
                w.fingertip_geom in (w.data.contact[i].geom1, w.data.contact[i].geom2) and w.data.contact[i].dist < -1e-4
                for i in range(w.data.ncon)
            ):
                res.start_collision = True
                break
            lengths = np.linalg.norm(np.diff(seg, axis=0), axis=1)
            cum = np.concatenate([[0.0], np.cumsum(lengths)])
            total = cum[-1]
            n = int(np.ceil(total / (self.push_speed * dt)))
            for k in range(1, n + 1):
                s = min(total, k * self.push_speed * dt)
                i = min(int(np.searchsorted(cum, s, side="right")) - 1, len(seg) - 2)
                a = 0.0 if lengths[i] == 0 else (s - cum[i]) / lengths[i]
                target_t = seg[i] + a * (seg[i + 1] - seg[i])
                target = w.T_base_table[:3, :3] @ target_t + w.T_base_table[:3, 3]
                w.data.ctrl[:3] = target - w.finger_body_pos0
                mujoco.mj_step(w.model, w.data)
                t_sim += dt
                if k % self.record_every == 0:
                    res.tracked.append(self.finger_position())
                    f = self._finger_force()
                    res.max_force = max(res.max_force, f)
                    if f > self.force_limit:
                        res.stopped_by_force = True
                        break
            # Hold still for a moment so the push ends the way a real arm decelerates.
            mujoco.mj_step(w.model, w.data, nstep=max(1, int(0.05 / dt)))
            t_sim += 0.05
        self._set_finger(np.array([0.0, 0.0, FINGER_PARK_HEIGHT]))
        # Up to settle_time, but no longer than it takes the objects to come to rest.
        res.sim_time = t_sim + w.settle(self.settle_time)
        return res
