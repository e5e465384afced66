"""A scripted baseline: clear an accessible taller obstacle, else push the target into free space.

- If push-obstacle is valid, push from above the target toward the nearest taller obstacle
  pixel (through it, away from the target).
- Else, if slide is valid (walls, target at a wall), slide.
- Else push the target along the direction with the most free room: free distance along the
  ray (to the first obstacle cell, or to the table edge less a margin so it stays on the
  table), scored over 32 directions; the push distance goes as far as d_sing past the clutter
  allows, within the primitive's range.
"""

from __future__ import annotations

import math

import numpy as np

from policies.agents.base import Decision, valid_primitives
from policies.features import FeatureSpec, Observation
from policies.primitives import push_obstacle, push_target, slide

N_DIRECTIONS = 32
EDGE_MARGIN = 0.06  # keep the target centre this far from the table edge


class HeuristicAgent:
    name = "heuristic"

    def __init__(self, spec: FeatureSpec, seed: int = 0):
        self.spec = spec

    def reseed(self, seed: int) -> None:  # deterministic
        pass

    def _obstacle_direction(self, obs: Observation) -> float:
        V = obs.V_push_obstacle
        ys, xs = np.nonzero(V > 0.75)
        c = (V.shape[0] - 1) / 2
        # Image rows grow with -y, columns with +x (policies.grid).
        dx, dy = xs - c, -(ys - c)
        i = int(np.argmin(dx * dx + dy * dy))
        return math.atan2(dy[i], dx[i])

    def _free_room(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        g = obs.grid
        thetas = np.linspace(-math.pi, math.pi, N_DIRECTIONS, endpoint=False)
        obstacles = obs.obstacles
        steps = np.arange(1, int(0.25 / g.pixel_size)) * g.pixel_size
        room = np.empty(N_DIRECTIONS)
        hx, hy = 0.5 * g.size_x, 0.5 * g.size_y
        for k, th in enumerate(thetas):
            u = np.array([math.cos(th), math.sin(th)])
            pts = obs.target_xy[None, :] + steps[:, None] * u[None, :]
            rc = g.xy_to_rc(pts)
            inside = g.in_bounds(rc)
            hit = np.zeros(len(steps), bool)
            hit[inside] = obstacles[rc[inside, 0], rc[inside, 1]]
            free = steps[np.argmax(hit)] if hit.any() else steps[-1]
            # Distance to the edge along u, less a margin.
            tx = (hx - np.sign(u[0]) * obs.target_xy[0]) / abs(u[0]) if abs(u[0]) > 1e-9 else np.inf
            ty = (hy - np.sign(u[1]) * obs.target_xy[1]) / abs(u[1]) if abs(u[1]) > 1e-9 else np.inf
            room[k] = min(free, min(tx, ty) - EDGE_MARGIN)
        return thetas, room

    def decide(self, obs: Observation) -> Decision:
        spec = self.spec
        valid = valid_primitives(obs, spec)
        if valid["push_obstacle"]:
            th = self._obstacle_direction(obs)
            return Decision("push_obstacle", (th,), push_obstacle(obs, th, spec), {}, valid, "nearest taller obstacle")
        if valid["slide"]:
            return Decision("slide", (), slide(obs, spec), {}, valid, "target at a wall")
        thetas, room = self._free_room(obs)
        k = int(np.argmax(room))
        dmin, dmax = spec.push_target_distance
        d = float(np.clip(room[k] - obs.target_half_size, dmin, dmax))
        th = float(thetas[k])
        scores = {f"room@{math.degrees(t):.0f}": float(r) for t, r in zip(thetas[::4], room[::4])}
        return Decision("push_target", (th, d), push_target(obs, th, d, spec), scores, valid, "most free room")
