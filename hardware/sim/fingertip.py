"""Fingertip mode: the paper's floating finger executing push paths, with no arm.

The finger is placed at the start of each contact path (a collision there is reported, as in
the paper, where it ends the episode), then driven along the path at the push speed by stiff
position actuators, so objects move by real contact physics. A push stops early when the
finger presses on a wall or the table harder than the force limit (12 N in the paper).

On a randomised twin (its ``draw``, hardware.sim.randomize) the finger does not quite do what
it is told: it runs each path at the episode's speed scale times the push speed, shifted
sideways (to the left of the path's overall direction, or the right) by the episode's offset.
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
    """Executes contact paths with the floating finger.

    Every round(check_period / step) physics steps of a push the finger's position is recorded
    and its contact force checked. After each path the finger holds for `hold_time`; after the
    last one it is parked out of view and the scene settles until nothing moves
    (TwinWorld.settle_still), at most `settle_time`."""

    def __init__(self, source, push_speed: float = 0.1, settle_time: float = 0.5, force_limit: float = 12.0,
                 check_period: float = 0.01, hold_time: float = 0.05):
        self._source = source
        self.push_speed = push_speed
        self.settle_time = settle_time
        self.force_limit = force_limit
        self.check_period = check_period
        self.hold_time = hold_time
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

    def _finger_contacts(self) -> np.ndarray:
        w = self.world
        d = w.data
        if not d.ncon:
            return np.zeros(0, dtype=int)
        g = d.contact.geom[: d.ncon]
        return np.nonzero((g[:, 0] == w.fingertip_geom) | (g[:, 1] == w.fingertip_geom))[0]

    def _finger_force(self) -> float:
        """Total normal force on the finger (N). Pushing a free 50 g box takes a fraction of
        a newton, so a large force means the finger is blocked: by the table, a wall, or a
        box jammed against a wall."""
        w = self.world
        m, d = w.model, w.data
        f = 0.0
        for i in self._finger_contacts():
            mujoco.mj_contactForce(m, d, int(i), self._force)
            f += abs(self._force[0])
        return f

    def _actual(self, seg: np.ndarray) -> tuple[np.ndarray, float]:
        """(the path the finger really follows, its speed): the commanded ones on a plain twin."""
        draw = getattr(self._source, "draw", None)
        if draw is None:
            return seg, self.push_speed
        along = seg[-1, :2] - seg[0, :2]
        n = np.linalg.norm(along)
        left = np.array([-along[1], along[0], 0.0]) / n if n > 1e-9 else np.zeros(3)
        return seg + draw.push_offset * left, self.push_speed * draw.push_speed_scale

    def _targets(self, seg: np.ndarray, dt: float, speed: float) -> np.ndarray:
        """Actuator targets (n x 3), one per physics step: the finger moves along the path at
        ``speed``, the last step ending on its last point."""
        w = self.world
        lengths = np.linalg.norm(np.diff(seg, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(lengths)])
        total = cum[-1]
        n = int(np.ceil(total / (speed * dt)))
        s = np.minimum(total, np.arange(1, n + 1) * speed * dt)
        i = np.minimum(np.searchsorted(cum, s, side="right") - 1, len(seg) - 2)
        L = lengths[i]
        a = np.where(L == 0, 0.0, (s - cum[i]) / np.where(L == 0, 1.0, L))
        p_table = seg[i] + a[:, None] * (seg[i + 1] - seg[i])
        return (p_table @ w.T_base_table[:3, :3].T + w.T_base_table[:3, 3]) - w.finger_body_pos0

    def execute(self, segments) -> FingertipResult:
        w = self.world
        m, d = w.model, w.data
        dt = m.opt.timestep
        every = max(1, int(round(self.check_period / dt)))
        res = FingertipResult()
        t_sim = 0.0
        for seg in segments:
            seg, speed = self._actual(np.asarray(seg, dtype=float))
            self._set_finger(seg[0])
            if any(d.contact.dist[i] < -1e-4 for i in self._finger_contacts()):
                res.start_collision = True
                break
            ctrl, step = d.ctrl, mujoco.mj_step
            for k, target in enumerate(self._targets(seg, dt, speed), start=1):
                ctrl[:3] = target
                step(m, d)
                t_sim += dt
                if k % every == 0:
                    res.tracked.append(self.finger_position())
                    f = self._finger_force()
                    res.max_force = max(res.max_force, f)
                    if f > self.force_limit:
                        res.stopped_by_force = True
                        break
            # Hold still for a moment so the push ends the way a real arm decelerates.
            hold = max(1, int(round(self.hold_time / dt)))
            mujoco.mj_step(m, d, nstep=hold)
            t_sim += hold * dt
        self._set_finger(np.array([0.0, 0.0, FINGER_PARK_HEIGHT]))
        # Until nothing moves, at most settle_time.
        res.sim_time = t_sim + w.settle_still(self.settle_time)
        return res
