"""What a primitive is to the rest of the code: a registry entry.

A ``Primitive`` has a name (the paper's word), an action space, a validity test (can it
change the scene in this observation, and if not why), the visual state its networks see, and
its execution: the ``Push`` geometry for an action (or an ``Invalid`` with the reason).
Agents, bundles, training and run records read the names from ``policies.primitives.REGISTRY``.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import numpy as np

from policies.push import Invalid, Push


class ActionSpace(NamedTuple):
    """Box action space of a primitive: names, units ("rad" or "m"), low, high (an angle is
    half-open: [-pi, pi))."""

    names: tuple[str, ...]
    units: tuple[str, ...]
    low: np.ndarray
    high: np.ndarray

    @property
    def dim(self) -> int:
        return len(self.names)

    def from_unit(self, u) -> np.ndarray:
        """Map an action in [-1, 1]^dim (a tanh output) to this range."""
        u = np.clip(np.asarray(u, dtype=float), -1.0, 1.0)
        return self.low + 0.5 * (u + 1.0) * (self.high - self.low)

    def to_unit(self, a) -> np.ndarray:
        a = np.asarray(a, dtype=float)
        return 2.0 * (a - self.low) / (self.high - self.low) - 1.0

    def describe(self, action) -> str:
        """"theta=  30.0 deg d= 5.0 cm" for people (records, prompts)."""
        parts = []
        for name, unit, v in zip(self.names, self.units, action):
            parts.append(f"{name}={math.degrees(v):6.1f} deg" if unit == "rad" else f"{name}={v * 100:4.1f} cm")
        return " ".join(parts)


class Primitive(NamedTuple):
    name: str
    params: tuple[str, ...]  # the action's parameter names (empty: none)
    action_space: Callable[[object], ActionSpace]  # spec -> space
    valid: Callable[[object, object], tuple[bool, str]]  # (obs, spec) -> (valid, why not)
    visual_state: Callable[[object], np.ndarray]  # obs -> the V its networks see
    push: Callable[[object, tuple, object], Push | Invalid]  # (obs, action, spec) -> geometry


def unit(theta: float) -> np.ndarray:
    return np.array([math.cos(theta), math.sin(theta)])


def check_theta(theta) -> float:
    theta = float(theta)
    if not math.isfinite(theta):
        raise ValueError(f"theta must be finite, got {theta}")
    return theta


def segment(points_xy, z: float) -> np.ndarray:
    p = np.asarray(points_xy, dtype=float).reshape(-1, 2)
    return np.column_stack([p, np.full(len(p), float(z))])


ALWAYS_VALID: Callable[[object, object], tuple[bool, str]] = lambda obs, spec: (True, "")  # noqa: E731


def wall_room(obs, xy, u: np.ndarray, spec) -> float:
    """How far (m) the finger's centre may travel from ``xy`` along the unit vector ``u``
    before it meets a wall: the walls' inner faces are the table edges, and the finger keeps
    fingertip_radius + finger_clearance from them. Infinite in a cell without walls."""
    if not obs.walls:
        return math.inf
    reach = spec.finger_reach
    room = math.inf
    for axis, half in ((0, 0.5 * obs.grid.size_x - reach), (1, 0.5 * obs.grid.size_y - reach)):
        if abs(u[axis]) > 1e-12:
            room = min(room, (half - math.copysign(1.0, u[axis]) * float(xy[axis])) / abs(u[axis]))
    return max(room, 0.0)
