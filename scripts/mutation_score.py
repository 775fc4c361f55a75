"""Per-module mutation score from the last ``mutmut run`` (docs/testing.md).

Reads ``mutmut results --all true`` in the repository root and prints, per module, the mutants
killed (a test failed, or the run timed out), survived, with no covering test, and not run, and
the raw score killed / (killed + survived + no tests). Mutants judged equivalent are listed in
docs/testing.md and taken out of the denominator there, by hand.

Usage: python scripts/mutation_score.py [--survivors]
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from collections import Counter, defaultdict
from pathlib import Path

LINE = re.compile(r"^\s*(?P<name>[\w.]+)\.(?:x_|xǁ)\S*__mutmut_\d+: (?P<status>.+)$")
KILLED = {"killed", "timeout"}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--survivors", action="store_true", help="also list the surviving mutants")
    args = ap.parse_args()
    mutmut = Path(sys.executable).with_name("mutmut")
    out = subprocess.run([str(mutmut), "results", "--all", "true"], capture_output=True,
                         text=True, check=False)
    if out.returncode != 0:
        print(f"mutmut results failed: {out.stderr.strip()}", file=sys.stderr)
        return 1
    counts: dict[str, Counter[str]] = defaultdict(Counter)
    survivors: dict[str, list[str]] = defaultdict(list)
    for line in out.stdout.splitlines():
        m = LINE.match(line)
        if not m:
            continue
        module, status = m["name"], m["status"].strip()
        counts[module][status] += 1
        if status in ("survived", "no tests"):
            survivors[module].append(line.strip())
    print(f"{'module':42s} {'killed':>7s} {'surv.':>6s} {'no test':>7s} {'not run':>7s} {'score':>6s}")
    for module in sorted(counts):
        c = counts[module]
        killed = sum(c[s] for s in KILLED)
        surv, none = c["survived"], c["no tests"]
        rest = sum(c.values()) - killed - surv - none
        done = killed + surv + none
        score = f"{100 * killed / done:5.1f}%" if done else "    -"
        print(f"{module:42s} {killed:7d} {surv:6d} {none:7d} {rest:7d} {score:>6s}")
    if args.survivors:
        for module in sorted(survivors):
            print(f"\n{module}")
            for s in survivors[module]:
                print(f"  {s}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
