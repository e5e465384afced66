"""The Gymnasium action of the twin environment, from the primitive registry.

``Dict({"primitive": Discrete(n), "params": Box(-1, 1, (m,), float64)})``:

- ``primitive`` i is the i-th entry of ``policies.primitives.REGISTRY`` (registry order: 0
  push_target, 1 push_obstacle, 2 slide, as registered today);
- ``params`` (float64, so an action the app's agents computed in float64 arrives exactly:
  contacts are chaotic, and a float32 rounding of 1e-7 rad can turn an episode; float32
  actions are accepted as they are) is padded to m, the largest parameter count of any registered primitive; the
  chosen primitive reads its first ``dim`` entries and ignores the rest. Each entry maps
  linearly from [-1, 1] onto that parameter's range (``ActionSpace.from_unit``; a tanh
  output maps directly): push_target (theta, d) = (pi * u0, d_min + (u1 + 1) / 2 *
  (d_max - d_min)); push_obstacle theta = pi * u0; slide has none. Values outside [-1, 1]
  are clipped; a non-finite value is a ValueError, and so is a primitive that is not a whole
number in range (1.7 is refused, not truncated to 1; so are True, NaN and "1").
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from gymnasium import spaces

from policies.primitives import REGISTRY


class Decoded(NamedTuple):
    primitive: str
    params: tuple[float, ...]  # in the primitive's units (rad, m)


class ActionCodec:
    """The Dict action space for ``spec`` and its mapping to (primitive, parameters)."""

    def __init__(self, spec) -> None:
        self.names: tuple[str, ...] = tuple(REGISTRY)
        self.spaces = {n: REGISTRY[n].action_space(spec) for n in self.names}
        self.width = max([s.dim for s in self.spaces.values()] + [1])  # Box needs one entry at least
        self.space = spaces.Dict({
            "primitive": spaces.Discrete(len(self.names)),
            "params": spaces.Box(-1.0, 1.0, (self.width,), np.float64),
        })

    def decode(self, action) -> Decoded:
        """(primitive, parameters in its units); a ValueError for an action outside the space:
        a primitive that is not a whole number in range (1.7, True, NaN, "1" and 3 are
        refused, never truncated), params not ``width`` finite real numbers."""
        try:
            if set(action) != {"primitive", "params"}:
                raise KeyError("keys")
            raw_i, raw_u = action["primitive"], np.asarray(action["params"])
        except (KeyError, TypeError, IndexError, ValueError) as e:
            raise ValueError(f"action must be {{'primitive': int, 'params': {self.width} floats}}, got {action!r}") from e
        i = np.asarray(raw_i)
        if isinstance(raw_i, (bool, np.bool_)) or i.shape != () or i.dtype.kind not in "iu":
            raise ValueError(f"action primitive must be a whole number 0..{len(self.names) - 1} "
                             f"({', '.join(self.names)}), got {raw_i!r}")
        i = int(i)
        if raw_u.dtype.kind not in "fiu":  # no bools, strings, complex numbers or objects
            raise ValueError(f"action params must be {self.width} finite numbers in [-1, 1], got {raw_u.tolist()!r}")
        u = raw_u.astype(float)
        if not 0 <= i < len(self.names):
            raise ValueError(f"action primitive {i} outside 0..{len(self.names) - 1} ({', '.join(self.names)})")
        if u.shape != (self.width,) or not np.all(np.isfinite(u)):
            raise ValueError(f"action params must be {self.width} finite numbers in [-1, 1], got {u.tolist()}")
        name = self.names[i]
        space = self.spaces[name]
        values = space.from_unit(u[:space.dim]) if space.dim else ()
        return Decoded(name, tuple(float(v) for v in values))

    def encode(self, primitive: str, params=()) -> dict:
        """The Dict action of ``primitive`` with parameters in its units (the inverse of
        ``decode``, for scripted and recorded actions)."""
        space = self.spaces[primitive]
        u = np.zeros(self.width, np.float64)
        if space.dim:
            u[:space.dim] = np.clip(space.to_unit(params), -1.0, 1.0)
        return {"primitive": self.names.index(primitive), "params": u}

