"""Rounds of HG-DAgger vs MEGA-DAgger with two virtual operators; writes the table of docs/humans.md.

Runs, for each method, ``megadagger drive`` with two simulated operators of different P(U)
(round 1: they drive alone; rounds 2..N: the retrained novice drives and they take over), with
the novice evaluated after every round, then prints a Markdown table (rates with 95 % Wilson
intervals, person effort) and the CPU model.

    nice -n 10 python scripts/humans_rounds.py --out results/humans --episodes 10 --rounds 3
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

from megadagger.experiments.provenance import cpu_model


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/humans"))
    ap.add_argument("--episodes", type=int, default=10, help="per operator and round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--operators", default="ada:0.1,ben:0.6", help="name:P(U),name:P(U)")
    ap.add_argument("--track", default="twin-straights")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--table-only", action="store_true",
                    help="only print the table from an earlier run's rounds.json files")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    ops = [o.split(":") for o in a.operators.split(",")]
    rows = []
    for method in ("hg-dagger", "mega-dagger"):
        rec = a.out / f"{method}.parquet"
        if a.table_only:
            rounds = json.loads((a.out / f"{method}-rounds" / "rounds.json").read_text())
            rows += [(method, r["round"] + 1, r, r["evaluation"]) for r in rounds]
            continue
        if rec.exists():
            rec.unlink()
        cmd = [sys.executable, "-m", "megadagger.cli.main", "drive", "--track", a.track,
               "--episodes", str(a.episodes), "--rounds", str(a.rounds), "--method", method,
               "--out", str(rec), "--eval-episodes", str(a.eval_episodes), "--seed", str(a.seed)]
        for name, pu in ops:
            cmd += ["--operator", name, "--input", f"virtual:{pu}"]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True)
        wall = time.perf_counter() - t0
        ru = resource.getrusage(resource.RUSAGE_CHILDREN)
        rounds = json.loads((a.out / f"{method}-rounds" / "rounds.json").read_text())
        for r in rounds:
            ev = r["evaluation"]
            rows.append((method, r["round"] + 1, r, ev))
        print(f"{method}: {wall:.0f} s wall, {ru.ru_utime + ru.ru_stime:.0f} s CPU (all "
              "children so far)", file=sys.stderr)
    print("| method | round | driven by | takeovers / episode | person share of steps | "
          "novice overtake (95% CI) | novice collision (95% CI) |")
    print("|---|---|---|---|---|---|---|")
    for method, rnd, r, ev in rows:
        alone = r["policy"] is None and rnd == 1
        who = "people alone" if alone else "novice + takeover"
        o, c = ev["overtake_ci95"], ev["collision_ci95"]
        tk = "—" if alone else f"{r['takeovers_per_episode']:.2f}"
        print(f"| {method} | {rnd} | {who} | {tk} | "
              f"{r['person_share']:.2f} | {ev['overtake_rate']:.2f} [{o[0]:.2f}, {o[1]:.2f}] | "
              f"{ev['collision_rate']:.2f} [{c[0]:.2f}, {c[1]:.2f}] |")
    print(f"\nCPU: {cpu_model()}; operators {a.operators}; {a.episodes} episodes per operator and "
          f"round; novice evaluated on {a.eval_episodes} episodes after each round")
    return 0


if __name__ == "__main__":
    sys.exit(main())
