"""The emulated controller's joint reference: what the twin's position servos are asked to
follow, advanced once per control cycle by the command running (servoj, movej, speedj, a stop).

It stands for the UR controller's own trajectory generator, simplified: movej is a
synchronised trapezoid in joint space (the leading joint at the given speed and
acceleration), speedj ramps the joint speeds at the given acceleration, a stop decelerates
every joint to rest together, and servoj goes to the latest target at once, no faster than
the arm's joint speed limit (the real servoj also smooths with its lookahead time and gain;
this one does not, so the twin follows a servo stream a little more tightly than a real arm).

The speed slider (``advance``'s ``scale`` below 1) slows the progress as a controller's does:
a movej's clock runs at that fraction, and the servo targets are kept in order and played
back at that fraction of the rate they came in (each one for the servo time it came with, times
the points that came with it in one cycle), so
the reference falls behind the stream, and still reaches the last target once the stream has
stopped. At 1 the reference goes to the latest target at once, as before.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

# A servo target unchanged for this many cycles means the stream stopped: the velocity
# feed-forward decays to zero instead of carrying the last speed on.
_SERVO_STALE_CYCLES = 3


class JointReference:
    def __init__(self, q: np.ndarray, lower: np.ndarray, upper: np.ndarray, max_speed: np.ndarray):
        self.q = np.asarray(q, dtype=float).copy()
        self.qd = np.zeros_like(self.q)  # the reference's own speed (feed-forward to the servos)
        self._lower, self._upper = np.asarray(lower, float), np.asarray(upper, float)
        self._max_speed = np.asarray(max_speed, float)
        self.mode = "hold"
        self._target = self.q.copy()
        self._target_rate = np.zeros_like(self.q)
        self._same_target = 0
        self._move: tuple[np.ndarray, np.ndarray, float, float, float] | None = None
        self._t = 0.0
        self._speed_target = np.zeros_like(self.q)
        self._acc = 0.0
        # Slowed by the slider: the servo targets not yet played back, [target, time left,
        # servo time], and where the reference stood when the first of them began.
        self._backlog: deque = deque()
        self._from = self.q.copy()

    # ---- commands --------------------------------------------------------------------
    def reset(self, q: np.ndarray) -> None:
        """Hold still at q (after a stop by the safety system, or a teleport of the arm)."""
        self.q = np.asarray(q, dtype=float).copy()
        self.qd[:] = 0.0
        self._target = self.q.copy()
        self._target_rate[:] = 0.0
        self._backlog.clear()
        self._from = self.q.copy()
        self.mode = "hold"

    def servo(self, target: np.ndarray, servo_time: float, points: int = 1) -> None:
        """The latest servoj target; ``points``: how many servoj points came since the last
        cycle (a late host's burst: the controller takes only the latest, but the stream's own
        time moved on by all of them)."""
        target = np.asarray(target, dtype=float)
        if self.mode != "servo":
            self._target = self.q.copy()
            self._target_rate[:] = 0.0
            self._same_target = 0
            self._backlog.clear()
            self._from = self.q.copy()
            points = 1  # the packages before the stream began were other commands
        if np.any(target != self._target):
            span = servo_time * max(int(points), 1)
            self._backlog.append([target.copy(), span, span])
            # Rate of the target stream: the step over the time since the last new target.
            dt = max(servo_time, 1e-4) * (self._same_target + 1)
            self._target_rate = (target - self._target) / dt
            self._same_target = 0
        else:
            self._same_target += 1
            if self._same_target >= _SERVO_STALE_CYCLES:
                self._target_rate[:] = 0.0
        self._target = target.copy()
        self.mode = "servo"

    def move(self, q_to: np.ndarray, speed: float, acceleration: float) -> None:
        """A movej from the reference's position: a trapezoid in the leading joint."""
        q_to = np.clip(np.asarray(q_to, dtype=float), self._lower, self._upper)
        q0 = self.q.copy()
        dist = float(np.max(np.abs(q_to - q0)))
        v = max(float(speed), 1e-6)
        a = max(float(acceleration), 1e-6)
        if dist < 1e-12:
            self.mode, self._move = "hold", None
            self.qd[:] = 0.0
            return
        if dist < v * v / a:  # triangular profile: never reaches the speed
            t_acc = math.sqrt(dist / a)
            v = a * t_acc
            total = 2.0 * t_acc
        else:
            t_acc = v / a
            total = dist / v + t_acc
        self._move = (q0, q_to, v, a, total)
        self._t = 0.0
        self.mode = "move"

    def speed(self, qd: np.ndarray, acceleration: float) -> None:
        self._speed_target = np.clip(np.asarray(qd, dtype=float), -self._max_speed, self._max_speed)
        self._acc = max(float(acceleration), 1e-6)
        self.mode = "speed"

    def stop(self, deceleration: float) -> None:
        """Decelerate every joint to rest, together, at ``deceleration`` for the fastest."""
        self._acc = float(deceleration)
        self._speed_target = np.zeros_like(self.q)
        self._move = None
        self.mode = "stopping" if np.any(self.qd != 0.0) and self._acc > 0 else "hold"
        if self.mode == "hold":
            self.qd[:] = 0.0

    @property
    def target(self) -> np.ndarray:
        """Where the running command is heading: the latest servo target, a movej's end, else q."""
        if self.mode == "servo":
            return self._target
        if self.mode == "move" and self._move is not None:
            return self._move[1]
        return self.q

    @property
    def at_rest(self) -> bool:
        return self.mode == "hold"

    # ---- one control cycle ---------------------------------------------------------------
    def advance(self, dt: float, scale: float = 1.0) -> None:
        """One cycle of dt; ``scale`` is the speed slider (0..1)."""
        if self.mode == "servo" and scale < 1.0:
            self._play_backlog(dt * max(scale, 0.0), dt)
        elif self.mode == "servo":
            self._backlog.clear()
            self._from = self.q.copy()
            step = self._target - self.q
            limit = self._max_speed * dt
            scale = float(np.max(np.abs(step) / limit)) if np.any(limit > 0) else 0.0
            if scale > 1.0:
                step = step / scale
            self.q = self.q + step
            self.qd = np.clip(self._target_rate, -self._max_speed, self._max_speed)
        elif self.mode == "move" and self._move is not None:
            q0, q1, v, a, total = self._move
            self._t = min(self._t + dt * max(min(scale, 1.0), 0.0), total)
            dist = float(np.max(np.abs(q1 - q0)))
            s, sd = _trapezoid(self._t, dist, v, a, total)
            self.q = q0 + (q1 - q0) * (s / dist)
            self.qd = (q1 - q0) * (sd / dist)
            if self._t >= total:
                self.q = q1.copy()
                self.qd[:] = 0.0
                self.mode, self._move = "hold", None
        elif self.mode in ("speed", "stopping"):
            self._ramp_speed(dt)
            self.q = self.q + self.qd * dt
            if self.mode == "stopping" and not np.any(self.qd):
                self.mode = "hold"
        else:
            self.qd[:] = 0.0
        # The joint range is a hard wall for the reference, as the controller's joint limits.
        clipped = np.clip(self.q, self._lower, self._upper)
        if np.any(clipped != self.q):
            self.q = clipped
            self.qd[:] = 0.0
            if self.mode != "servo":
                self.mode = "hold"

    def _play_backlog(self, budget: float, dt: float) -> None:
        """Slowed servoing: ``budget`` s of the stream's own time, played back in order."""
        if not self._backlog:
            self._from = self.q.copy()
        while self._backlog and budget > 0.0:
            entry = self._backlog[0]
            if budget < entry[1]:
                entry[1] -= budget
                break
            budget -= entry[1]
            self._from = entry[0]
            self._backlog.popleft()
        if self._backlog:
            target, left, full = self._backlog[0]
            goal = self._from + (target - self._from) * (1.0 - left / full)
        else:
            goal = self._from
        step = goal - self.q
        limit = self._max_speed * dt
        worst = float(np.max(np.abs(step) / limit))
        if worst > 1.0:
            step = step / worst
        self.qd = step / dt
        self.q = self.q + step

    def _ramp_speed(self, dt: float) -> None:
        diff = self._speed_target - self.qd
        worst = float(np.max(np.abs(diff)))
        if worst == 0.0:
            return
        step = self._acc * dt
        if step >= worst or self._acc <= 0:
            self.qd = self._speed_target.copy()
        else:
            self.qd = self.qd + diff * (step / worst)  # every joint arrives at the same time


def _trapezoid(t: float, dist: float, v: float, a: float, total: float) -> tuple[float, float]:
    """(distance, speed) along a rest-to-rest trapezoid of peak speed v at time t."""
    t_acc = v / a
    if t <= t_acc:
        return 0.5 * a * t * t, a * t
    if t >= total - t_acc:
        r = max(total - t, 0.0)
        return dist - 0.5 * a * r * r, a * r
    return 0.5 * a * t_acc * t_acc + v * (t - t_acc), v
