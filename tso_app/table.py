"""Table I by one command: every row the twin can reach, each evaluated on the same seeds,
beside the paper's figure.

A row is a policy (a committed bundle, or a baseline) on an env under a protocol
(policies.outcome.PROTOCOLS). GTI ([21] in the paper) needs a grasp primitive this app does
not have; it is left out and the table's footer says so.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from tso_app.paper import paper_row


class Row(NamedTuple):
    policy: str  # the paper's name for it
    env: str
    protocol: str
    bundle: str | None  # a folder under policies/exported/, or None for a baseline
    baseline: str | None
    note: str


ROWS: tuple[Row, ...] = (
    Row("TSO", "env1", "tso", "tso-env1", None, "the modular agent"),
    Row("SDQN", "env1", "tso", "sdqn-env1", None, "discrete SplitDQN baseline [23]"),
    Row("Random", "env1", "paper-random", None, "random", "random primitive, the paper's harsher rules"),
    Row("Asym", "env1", "tso", "push-target-asym-env1", None, "push-target only, asymmetric critic"),
    Row("No-Asym", "env1", "tso", "push-target-sym-env1", None, "push-target only, no asymmetry"),
    Row("TSO", "env2", "tso", "tso-env2", None, "the modular agent on Env-2"),
    Row("TSO-walls-3", "env3", "tso", "tso-walls-3", None, "with walls, three primitives (slide)"),
    Row("TSO-walls-2", "env3", "tso", "tso-env1", None, "with walls, the Env-1 agent's two primitives"),
    Row("Heuristic", "env1", "tso", None, "heuristic", "the scripted baseline (not in the paper)"),
)
FOOTER = ("GTI [21] needs a grasp primitive, which this app does not have: it is left out. Paper figures: Table I "
          "of the paper (1000 episodes, success within 15 actions).")


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % interval of a success rate (Wilson score)."""
    if n == 0:
        return 0.0, 0.0
    p = successes / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)


def with_paper(row: Row, result: dict) -> dict:
    """The JSON row: the measured figures, their 95 % intervals, and the paper's."""
    n = result["episodes"]
    wins = result["outcomes"].get("singulated", 0)
    lo, hi = wilson(wins, n)
    mean, std = result["mean_actions"], result["std_actions"]
    half = 1.96 * std / math.sqrt(wins) if wins and std is not None else None
    paper = paper_row(row.policy, row.env)
    out = {"policy": row.policy, "env": row.env, "protocol": row.protocol, "episodes": n,
           "success_rate": result["success_rate"], "success_rate_95": [lo, hi], "mean_actions": mean,
           "mean_actions_95": None if half is None else [mean - half, mean + half], "std_actions": std,
           "outcomes": result["outcomes"], "agent": result.get("agent", ""), "note": row.note,
           "paper": None if paper is None else {"success_rate": paper.success / 100, "mean_actions": paper.mean_actions,
                                                "std_actions": paper.std_actions}}
    if paper is not None:
        out["gap"] = {"success_rate": result["success_rate"] - paper.success / 100,
                      "mean_actions": None if mean is None else mean - paper.mean_actions}
    return out


def print_table(rows: list[dict], missing: list[str], stream) -> None:
    head = (f"{'policy':<13s} {'env':<5s} {'protocol':<12s} {'episodes':>8s}  {'success % (95 %)':<19s} "
            f"{'actions':>7s} {'std':>5s}  {'paper %':>7s} {'paper act':>9s}  {'gap':>6s}")
    print(head, file=stream)
    print("-" * len(head), file=stream)
    for r in rows:
        lo, hi = r["success_rate_95"]
        ma = "-" if r["mean_actions"] is None else f"{r['mean_actions']:.2f}"
        sa = "-" if r["std_actions"] is None else f"{r['std_actions']:.2f}"
        p = r["paper"]
        ps = "-" if p is None else f"{100 * p['success_rate']:.1f}"
        pa = "-" if p is None else f"{p['mean_actions']:.2f}"
        gap = "-" if p is None else f"{100 * r['gap']['success_rate']:+.1f}"
        succ = f"{100 * r['success_rate']:5.1f} ({100 * lo:4.1f}-{100 * hi:5.1f})"
        print(f"{r['policy']:<13s} {r['env']:<5s} {r['protocol']:<12s} {r['episodes']:>8d}  {succ:<19s} {ma:>7s} "
              f"{sa:>5s}  {ps:>7s} {pa:>9s}  {gap:>6s}", file=stream)
    for m in missing:
        print(f"(not evaluated: {m})", file=stream)
    print(FOOTER, file=stream)
