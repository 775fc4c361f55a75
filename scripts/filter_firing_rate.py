"""How often the CBF data filter would end episodes of an expert (docs/learning.md table).

For each track and P(U), records episodes 0..N-1 of the paired evaluation start list and counts
those with a transition whose σ falls below 0 (the paper's threshold) and below -0.1 (the
authors' code), and where the first one happened (distance to the wall, m).

Usage: python scripts/filter_firing_rate.py [--episodes 20] [--p-undesired 0 0.5] TRACK ...
"""

from __future__ import annotations

import argparse

import numpy as np

from megadagger.scenarios import ExpertController, make_expert
from megadagger.scenarios.record import record_rollout
from megadagger.tracks import load_track


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tracks", nargs="+", help="built-in track names or F1TENTH directories")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--p-undesired", type=float, nargs="+", default=[0.0, 0.5])
    ap.add_argument("--seed", type=int, default=0, help="evaluation seed of the start list")
    args = ap.parse_args()
    print("| track | P(U) | episodes with σ < 0 | σ < -0.1 | median wall distance at the first σ < 0 (m) |")
    print("|---|---|---|---|---|")
    for name in args.tracks:
        track = load_track(name)
        for pu in args.p_undesired:
            expert = make_expert(track, pu)
            below0 = below01 = 0
            d_first = []
            for k in range(args.episodes):
                rec = record_rollout(ExpertController(expert), track, episode=k, seed=args.seed)
                if (rec.safety < 0).any():
                    below0 += 1
                    d_first.append(float(rec.d_wall[int(np.argmax(rec.safety < 0))]))
                below01 += int((rec.safety < -0.1).any())
            med = f"{np.median(d_first):.2f}" if d_first else "–"
            print(f"| {name} | {pu:g} | {below0} / {args.episodes} | {below01} / {args.episodes} | {med} |")


if __name__ == "__main__":
    main()
