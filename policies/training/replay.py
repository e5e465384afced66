"""A ring buffer of transitions kept as named NumPy arrays (the high level's and SDQN's replay).

A subclass fills ``self.arrays`` (name -> array with ``capacity`` rows) and writes row
``self.i`` in its own ``add``, then calls ``_advance``. Sampling, checkpoint state and
loading are the same for every layout.
"""

from __future__ import annotations

import numpy as np
import torch


class ArrayReplay:
    def __init__(self, capacity: int, arrays: dict[str, np.ndarray]):
        self.n, self.i, self.cap = 0, 0, capacity
        self.arrays = arrays

    def _advance(self) -> None:
        self.i = (self.i + 1) % self.cap
        self.n = min(self.n + 1, self.cap)

    def sample(self, rng: np.random.Generator, k: int) -> dict[str, torch.Tensor]:
        idx = rng.integers(0, self.n, k)
        return {key: torch.from_numpy(v[idx]) for key, v in self.arrays.items()}

    def state(self) -> dict:
        return {"n": self.n, "i": self.i, **{k: v[: self.n].copy() for k, v in self.arrays.items()}}

    def load(self, st: dict) -> None:
        for k, v in self.arrays.items():
            v[: st["n"]] = st[k]
        self.n, self.i = st["n"], st["i"]
