"""The paper's Table I (REFERENCE figures), for printing beside the app's own rows."""

from __future__ import annotations

from typing import NamedTuple


class PaperRow(NamedTuple):
    success: float  # %
    mean_actions: float
    std_actions: float

    def __str__(self) -> str:
        return f"{self.success:.1f} % success, {self.mean_actions:.2f} +- {self.std_actions:.2f} actions"


# (policy, env) -> the paper's row; 1000 episodes, success within 15 steps.
TABLE_I: dict[tuple[str, str], PaperRow] = {
    ("TSO", "env1"): PaperRow(93.9, 3.68, 1.99),
    ("SDQN", "env1"): PaperRow(83.4, 3.19, 1.43),
    ("Random", "env1"): PaperRow(13.7, 4.64, 2.21),
    ("Asym", "env1"): PaperRow(89.8, 2.93, 1.77),
    ("No-Asym", "env1"): PaperRow(72.4, 2.96, 1.85),
    ("TSO", "env2"): PaperRow(90.5, 3.04, 2.30),
    ("TSO-walls-3", "env3"): PaperRow(86.2, 3.88, 2.87),
    ("TSO-walls-2", "env3"): PaperRow(76.6, 3.12, 2.10),
    ("TSO", "real"): PaperRow(82.5, 3.42, 2.01),
}


def paper_row(policy: str, env: str) -> PaperRow | None:
    return TABLE_I.get((policy, env))
