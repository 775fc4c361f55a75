"""Evaluation speed: 100 expert rollouts of the overtaking scenario on one core.

Target (issue 4): an evaluation of 100 rollouts of an expert in under 10 s on one core.
Baseline, measured in the same run: the same 100 episodes run one after the other, one env at a
time (``OvertakingScenario(track, 1)``, the structure of the authors' evaluation loop, but with
this package's kernels); the batched ``evaluate`` steps all 100 envs together.

Usage: python bench/bench_eval.py [--track twin-straights] [--n 100] [--pu 0.5] [--json]
"""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402


def sequential(track, n: int, seed: int, pu: float) -> tuple[float, dict[str, int]]:
    """The same episodes one at a time (start list and episode ids as ``evaluate``)."""
    import numpy as np

    from megadagger.scenarios import ExpertController, OvertakingScenario, make_expert
    from megadagger.scenarios.evaluate import episode_ids, start_points
    from megadagger.scenarios.overtaking import OUTCOMES

    starts = start_points(track, n, seed)
    eids = episode_ids(n, seed)
    ctl = ExpertController(make_expert(track, pu))
    sc = OvertakingScenario(track, 1, seed=seed)
    counts = dict.fromkeys(OUTCOMES, 0)
    t0 = time.perf_counter()
    for k in range(n):
        sc.reset(np.array([starts[k]]))
        ctl.reset(eids[k:k + 1])
        for _ in range(sc.params.max_steps):
            if sc.done[0]:
                break
            sc.step(ctl(sc))
        counts[OUTCOMES[int(sc.outcome[0])]] += 1
    return time.perf_counter() - t0, counts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--track", default="twin-straights")
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pu", type=float, default=0.5, help="P(U) of the expert")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})

    from megadagger.scenarios import ExpertController, evaluate, make_expert
    from megadagger.tracks import load_track

    track = load_track(args.track)
    t0 = time.perf_counter()
    evaluate(ExpertController(make_expert(track, args.pu)), track, n=args.n, seed=args.seed)
    first = time.perf_counter() - t0  # includes loading cached kernels / compiling
    times, cpus = [], []
    res = None
    for _ in range(args.repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        res = evaluate(ExpertController(make_expert(track, args.pu)), track, n=args.n,
                       seed=args.seed)
        times.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    seq_s, seq_counts = sequential(track, args.n, args.seed, args.pu)
    best = min(times)
    out = {
        "track": track.name, "n": args.n, "p_undesired": args.pu, "seed": args.seed,
        "batched_s": best, "batched_all_s": times, "batched_cpu_s": min(cpus), "first_call_s": first,
        "sequential_s": seq_s, "speedup": seq_s / best,
        "counts_batched": res.counts, "counts_sequential": seq_counts,
        "target_s": 10.0, "machine": f"{platform.processor() or platform.machine()}, 1 core",
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"{args.n} rollouts, expert P(U)={args.pu:g}, {track.name}, one core")
    print(f"  batched evaluate   {best:6.2f} s  (first call {first:.2f} s)")
    print(f"  sequential loop    {seq_s:6.2f} s  (x{seq_s / best:.1f})")
    print(f"  outcomes batched {res.counts}")
    print(f"  outcomes sequential {seq_counts}  (same starts; LiDAR noise streams differ)")


if __name__ == "__main__":
    main()
