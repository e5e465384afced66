"""Two ``tso-app eval --out DIR`` runs of the same seeds side by side: each row with its
standard errors, and the paired comparison episode by episode.

    tso-app eval --env env1 --episodes 500 --baseline heuristic --workers 1 --out A   # one twin
    tso-app eval --env env1 --episodes 500 --baseline heuristic --workers 1 --out B   # the other
    python scripts/compare_eval_rows.py A B

Success rate +- sqrt(p (1 - p) / n); mean actions (over singulated episodes, as the row) +-
std / sqrt(n). Paired: the episodes whose outcome is the same, McNemar's exact test on
success (episodes that succeed in one run only), the mean action difference over the
episodes singulated in both.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path


def _episodes(folder: str) -> dict[int, dict]:
    rows = [json.loads(line) for line in (Path(folder) / "episodes.jsonl").read_text().splitlines() if line.strip()]
    return {r["scene_seed"]: r for r in rows}


def _row(eps: list[dict]) -> dict:
    n = len(eps)
    wins = [e["actions"] for e in eps if e["outcome"] == "singulated"]
    p = len(wins) / n
    mean = sum(wins) / len(wins) if wins else float("nan")
    sd = math.sqrt(sum((a - mean) ** 2 for a in wins) / (len(wins) - 1)) if len(wins) > 1 else float("nan")
    outcomes: dict[str, int] = {}
    for e in eps:
        outcomes[e["outcome"]] = outcomes.get(e["outcome"], 0) + 1
    return {"n": n, "success": p, "success_se": math.sqrt(p * (1 - p) / n), "mean_actions": mean,
            "mean_actions_se": sd / math.sqrt(len(wins)) if wins else float("nan"), "outcomes": outcomes}


def _mcnemar(b: int, c: int) -> float:
    """Two-sided exact p-value of b vs c discordant pairs."""
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    p = sum(math.comb(n, i) for i in range(k + 1)) / 2 ** n
    return min(1.0, 2 * p)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print(__doc__)
        return 2
    A, B = _episodes(argv[0]), _episodes(argv[1])
    seeds = sorted(set(A) & set(B))
    a, b = [A[s] for s in seeds], [B[s] for s in seeds]
    for name, eps in ((argv[0], a), (argv[1], b)):
        r = _row(eps)
        print(f"{name}: n={r['n']}  success {100 * r['success']:.1f} +- {100 * r['success_se']:.1f} %  "
              f"mean actions {r['mean_actions']:.2f} +- {r['mean_actions_se']:.2f}  outcomes {r['outcomes']}")
    same = sum(x["outcome"] == y["outcome"] for x, y in zip(a, b))
    only_a = sum(x["outcome"] == "singulated" and y["outcome"] != "singulated" for x, y in zip(a, b))
    only_b = sum(y["outcome"] == "singulated" and x["outcome"] != "singulated" for x, y in zip(a, b))
    both = [(x["actions"], y["actions"]) for x, y in zip(a, b) if x["outcome"] == y["outcome"] == "singulated"]
    d = [y - x for x, y in both]
    md = sum(d) / len(d) if d else float("nan")
    sd = math.sqrt(sum((v - md) ** 2 for v in d) / (len(d) - 1)) if len(d) > 1 else float("nan")
    same_actions = sum(x == y for x, y in both)
    print(f"paired over {len(seeds)} seeds: same outcome {same}/{len(seeds)}; singulated only in A {only_a}, only in B "
          f"{only_b} (McNemar p = {_mcnemar(only_a, only_b):.2f}); success B - A {100 * (only_b - only_a) / len(seeds):+.1f} "
          f"+- {100 * math.sqrt(only_a + only_b - (only_b - only_a) ** 2 / len(seeds)) / len(seeds):.1f} %; "
          f"actions B - A over {len(both)} singulated in both: {md:+.2f} +- {sd / math.sqrt(len(d)):.2f} "
          f"(same count in {same_actions})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
