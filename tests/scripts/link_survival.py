"""Issue 32's wording, 5 times out of 5: ``run --fake --rtde`` with its emulator frozen (SIGSTOP)
for 3 s and for 10 s mid-push, and killed (SIGKILL) mid-push; each must end with exit 3 and a
whole record. The suite runs each case once (tests/test_link.py); this runs them N times:

    ip netns exec NS env PYTHONPATH=. python tests/scripts/link_survival.py [N]

(the emulator binds fixed ports: a network namespace of its own keeps it from other runs).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from test_link import run_with_emulator_fault, whole_record_problems  # noqa: E402


def main(n: int) -> int:
    failures = 0
    for fault, seconds in (("freeze", 3.0), ("freeze", 10.0), ("kill", 0.0)):
        for i in range(n):
            out = Path(tempfile.mkdtemp(prefix="link-survival-")) / "r"
            t0 = time.monotonic()
            res = run_with_emulator_fault(out, fault, seconds)
            problems = whole_record_problems(out)
            ok = res["rc"] == 3 and not problems
            failures += not ok
            last = (res["stderr"].strip().splitlines() or [""])[-1]
            print(f"{fault} {seconds:g} s #{i + 1}: exit {res['rc']}, {'ok' if ok else 'FAILED'}; fault at "
                  f"{res['fault_at_s']:.1f} s, ended {res['after_s']:.1f} s after it, {time.monotonic() - t0:.0f} s in "
                  f"all; {problems or 'whole record'}; stderr: {last[:160]}", flush=True)
    print(f"{3 * n - failures}/{3 * n} ended in exit 3 with a whole record")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main(int(sys.argv[1]) if len(sys.argv) > 1 else 5))
