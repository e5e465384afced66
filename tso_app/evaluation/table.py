"""Table I by one command: every row the twin can reach, each evaluated on the same seeds,
beside the paper's figure.

A row is a policy (a committed bundle, or a baseline) on an env under a protocol
(policies.outcome.PROTOCOLS). GTI ([21] in the paper) needs a grasp primitive this app does
not have; it is left out and the table's footer says so.

The Real-proxy rows stand in for the paper's real-robot row (82.5 %, 3.42 actions): the Env-1
agent on Env-1 scenes under ``--randomize eval`` (household shapes, physics, the D415 noise
model, calibration errors), once in arm mode (the UR5e twin, its wrist D415 rendered, the
planner and the gate: "real-proxy") and once in fingertip mode on the same seeds (the rendered
overhead camera: "proxy-finger"); the table says how far apart the two are.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from tso_app.evaluation.paper import paper_row


class Row(NamedTuple):
    policy: str  # the paper's name for it
    env: str  # the row's name for its scenes (the generator's, unless ``scenes`` says)
    protocol: str
    bundle: str | None  # a folder under policies/exported/, or None for a baseline
    baseline: str | None
    note: str
    mode: str = "fingertip"
    randomize: str | None = None  # None: the command's --randomize (none by default)
    scenes: str | None = None  # the scene generator, when env names something else
    paper_env: str | None = None  # the paper's row to compare with, when env is not the paper's

    @property
    def generator(self) -> str:
        return self.scenes or self.env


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
    Row("TSO", "real-proxy", "tso", "tso-env1", None, "arm twin, wrist D415 noise model, household shapes "
        "(--randomize eval)", mode="arm", randomize="eval", scenes="env1", paper_env="real"),
    Row("TSO", "proxy-finger", "tso", "tso-env1", None, "real-proxy's seeds and draws in fingertip mode "
        "(rendered overhead camera)", randomize="eval", scenes="env1", paper_env="real"),
)
# The two rows whose gap the table reports (arm, fingertip).
PROXY_PAIR = (("TSO", "real-proxy"), ("TSO", "proxy-finger"))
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
    paper = paper_row(row.policy, row.paper_env or row.env)
    out = {"policy": row.policy, "env": row.env, "protocol": row.protocol, "episodes": n,
           "mode": row.mode, "randomize": result.get("randomize", "none"), "scenes": row.generator,
           "success_rate": result["success_rate"], "success_rate_95": [lo, hi], "mean_actions": mean,
           "mean_actions_95": None if half is None else [mean - half, mean + half], "std_actions": std,
           "outcomes": result["outcomes"], "agent": result.get("agent", ""), "note": row.note,
           "paper": None if paper is None else {"success_rate": paper.success / 100, "mean_actions": paper.mean_actions,
                                                "std_actions": paper.std_actions}}
    if paper is not None:
        out["gap"] = {"success_rate": result["success_rate"] - paper.success / 100,
                      "mean_actions": None if mean is None else mean - paper.mean_actions}
    if "wall_s" in result and n:
        out["seconds_per_episode"] = result["wall_s"] / n
    return out


def proxy_gap(rows: list[dict]) -> dict | None:
    """Real-proxy in arm mode against the same seeds in fingertip mode (None unless both ran on
    the same number of episodes)."""
    found = {(r["policy"], r["env"]): r for r in rows}
    arm, finger = (found.get(k) for k in PROXY_PAIR)
    if arm is None or finger is None or arm["episodes"] != finger["episodes"]:
        return None
    ma, mf = arm["mean_actions"], finger["mean_actions"]
    return {"episodes": arm["episodes"], "arm_success_rate": arm["success_rate"],
            "fingertip_success_rate": finger["success_rate"],
            "success_rate": arm["success_rate"] - finger["success_rate"],
            "mean_actions": None if ma is None or mf is None else ma - mf}


def print_table(rows: list[dict], missing: list[str], stream) -> None:
    head = (f"{'policy':<13s} {'env':<12s} {'protocol':<12s} {'episodes':>8s}  {'success % (95 %)':<19s} "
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
        print(f"{r['policy']:<13s} {r['env']:<12s} {r['protocol']:<12s} {r['episodes']:>8d}  {succ:<19s} {ma:>7s} "
              f"{sa:>5s}  {ps:>7s} {pa:>9s}  {gap:>6s}", file=stream)
    gap = proxy_gap(rows)
    if gap is not None:
        acts = "" if gap["mean_actions"] is None else f", {gap['mean_actions']:+.2f} actions"
        print(f"real-proxy, arm against fingertip mode on the same {gap['episodes']} seeds: "
              f"{100 * gap['arm_success_rate']:.1f} % vs {100 * gap['fingertip_success_rate']:.1f} % "
              f"({100 * gap['success_rate']:+.1f} points{acts})", file=stream)
    for m in missing:
        print(f"(not evaluated: {m})", file=stream)
    print(FOOTER, file=stream)
