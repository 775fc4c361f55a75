"""Measure what each candidate difference from the authors' construction does to the experts' rates.

Usage: ``python scripts/expert_calibration.py TRACK_DIR [--rollouts 100] [--seed 0]``

Every row evaluates the five paper experts (P(U) = 0.5, seeds 5392 6313 5065 7682 4864) and the
perfect expert (P(U) = 0) on the same paired start list, under our counting and the authors'
(``megadagger.scenarios.evaluate``'s ``counting``). Prints a Markdown table: pooled overtake and
collision rates of the five experts, the per-expert range, and the perfect expert's rates.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from megadagger.experts import PurePursuitParams
from megadagger.experts.lane_switcher import DEFAULT_EXPERT_SEEDS
from megadagger.scenarios import ExpertController, OvertakingScenario, evaluate, make_expert
from megadagger.scenarios.overtaking import ScenarioParams
from megadagger.sim import World
from megadagger.tracks import load_track


def _scenario(track, n: int, seed: int, params: ScenarioParams, ittc: bool) -> OvertakingScenario:
    sc = OvertakingScenario(track, n, params, seed=seed)
    if ittc:  # f1tenth_gym's wall rule: every car must be scanned
        p = sc.params
        sc.world = World(track.map, n, 2, integrator=p.integrator, dt=p.dt, angles=p.obs_angles,
                         scanned_agents=None, noise_std=p.noise_std, seed=seed, collision_model="ittc")
    return sc


def run_row(track, n: int, seed: int, expert_kw: dict, ittc: bool = False, pp: dict | None = None) -> dict:
    out: dict = {}
    for counting in ("ours", "authors"):
        params = ScenarioParams(end_on_overtake=(counting == "ours"))
        res = []
        for pu, s in [(0.5, s) for s in DEFAULT_EXPERT_SEEDS] + [(0.0, DEFAULT_EXPERT_SEEDS[0])]:
            ex = make_expert(track, pu, s, pure_pursuit=PurePursuitParams(**(pp or {})), **expert_kw)
            sc = _scenario(track, n, seed, params, ittc)
            r = evaluate(ExpertController(ex), track, n, seed, scenario=sc, counting=counting)
            res.append((r.rates["overtake"], r.rates["collision"], r.rates["collision_wall"],
                        r.rates["collision_opponent"]))
        a = np.array(res)
        out[counting] = {"experts": a[:5], "perfect": a[5]}
    return out


ROWS = [
    ("baseline (defaults: beside_min_angle = π/2, tolerance 5 cm, footprint walls)", {}, False, None),
    ("literal 'half of the scan' trigger (beside_min_angle = 0), as in the authors' code", {"beside_min_angle": 0.0}, False, None),
    ("literal trigger + zero tolerance (point inside the opponent's box)", {"beside_min_angle": 0.0, "opponent_tolerance": 0.0}, False, None),
    ("trigger at ≥ 60° from ahead (beside_min_angle = π/3)", {"beside_min_angle": np.pi / 3}, False, None),
    ("trigger at ≥ 120° from ahead (beside_min_angle = 2π/3)", {"beside_min_angle": 2 * np.pi / 3}, False, None),
    ("f1tenth_gym iTTC wall rule (half-length 0.165 m box), default trigger", {}, True, None),
    ("iTTC wall rule + literal trigger", {"beside_min_angle": 0.0}, True, None),
    ("pure-pursuit lookahead at rest 1.0 m (min_l)", {}, False, {"min_l": 1.0}),
    ("unclipped steering labels (steer_limit = 0)", {"steer_limit": 0.0}, False, None),
    ("no slowdown after a switch (slowdown_buffer = 0)", {"slowdown_buffer": 0}, False, None),
    ("min_l 1.0 + trigger at ≥ 105° (beside_min_angle = 7π/12)", {"beside_min_angle": 7 * np.pi / 12}, False, {"min_l": 1.0}),
    ("min_l 1.0 + trigger at ≥ 120° (beside_min_angle = 2π/3)", {"beside_min_angle": 2 * np.pi / 3}, False, {"min_l": 1.0}),
    ("min_l 1.0 + trigger at ≥ 135° (beside_min_angle = 3π/4)", {"beside_min_angle": 3 * np.pi / 4}, False, {"min_l": 1.0}),
    ("min_l 1.0 + trigger at ≥ 100° (beside_min_angle = 5π/9)", {"beside_min_angle": 5 * np.pi / 9}, False, {"min_l": 1.0}),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("track")
    ap.add_argument("--rollouts", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rows", type=str, default="", help="comma-separated row numbers (default all)")
    ap.add_argument("--per-expert", action="store_true", help="also print each expert's rates")
    a = ap.parse_args()
    track = load_track(a.track)
    pick = [int(x) for x in a.rows.split(",")] if a.rows else range(len(ROWS))
    print(f"track {track.name}, {a.rollouts} episodes per expert, seed {a.seed}\n")
    print("| # | variant | counting | pooled overtake | pooled collision | per-expert overtake | "
          "per-expert collision | wall / opp (pooled) | perfect overtake / collision |")
    print("|---|---|---|---|---|---|---|---|---|")
    for i in pick:
        label, kw, ittc, pp = ROWS[i]
        t0 = time.time()
        r = run_row(track, a.rollouts, a.seed, kw, ittc, pp)
        for c in ("ours", "authors"):
            e, p = r[c]["experts"], r[c]["perfect"]
            print(f"| {i} | {label} | {c} | {e[:, 0].mean():.3f} | {e[:, 1].mean():.3f} | "
                  f"{e[:, 0].min():.2f}–{e[:, 0].max():.2f} | {e[:, 1].min():.2f}–{e[:, 1].max():.2f} | "
                  f"{e[:, 2].mean():.3f} / {e[:, 3].mean():.3f} | {p[0]:.2f} / {p[1]:.2f} |", flush=True)
            if a.per_expert:
                print("|  | per seed " + ", ".join(f"{s}: {o:.2f}/{c:.2f}" for s, (o, c) in
                                                 zip(DEFAULT_EXPERT_SEEDS, e[:, :2], strict=True)) + " | | | | | | | |")
        print(f"<!-- row {i}: {time.time() - t0:.0f} s -->", flush=True)


if __name__ == "__main__":
    main()
