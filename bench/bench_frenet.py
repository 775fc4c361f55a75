"""Benchmark: Frenet projection of 1M points onto the default track's main lane, on one core.

Compares ``Lane.frenet`` (numba, grid candidates, exact) with a KD-tree-only nearest-vertex baseline
(``scipy.spatial.cKDTree.query``, workers=1, which does not even give s/d on segments) and a
brute-force numpy projection onto all segments (measured on a subset, scaled per point), all in
the same run. Usage: ``python bench/bench_frenet.py [--points N] [--repeat R] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from megadagger.tracks import DEFAULT_TRACK, load_track  # noqa: E402


def _best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def _brute(poly: np.ndarray, pts: np.ndarray) -> np.ndarray:
    u = np.roll(poly, -1, axis=0) - poly
    l2 = (u * u).sum(-1)
    rel = pts[:, None, :] - poly[None]
    t = np.clip((rel * u).sum(-1) / l2, 0.0, 1.0)
    return np.linalg.norm(rel - t[..., None] * u, axis=-1).min(axis=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()

    lane = load_track(DEFAULT_TRACK).lane(0)
    rng = np.random.default_rng(0)
    pts = lane.to_xy(rng.uniform(0, lane.length, args.points), rng.uniform(-1.5, 1.5, args.points))
    t0 = time.perf_counter()
    lane.frenet(pts[:10])  # JIT (cached) + grid build
    setup = time.perf_counter() - t0
    t_frenet = _best(lambda: lane.frenet(pts), args.repeat)
    tree = cKDTree(lane.xy)
    t_kd = _best(lambda: tree.query(pts, workers=1), max(1, args.repeat // 2))
    sub = pts[:4000]
    t_brute = _best(lambda: _brute(lane.xy, sub), 2) * (len(pts) / len(sub))
    res = {
        "machine": "2-core CPU (one core used)",
        "points": args.points,
        "lane_points": len(lane),
        "first_call_s": setup,
        "frenet_s": t_frenet,
        "frenet_points_per_s": args.points / t_frenet,
        "kdtree_nearest_vertex_s": t_kd,
        "bruteforce_numpy_s_extrapolated": t_brute,
        "speedup_vs_kdtree": t_kd / t_frenet,
        "speedup_vs_bruteforce": t_brute / t_frenet,
    }
    if args.json:
        print(json.dumps(res))
        return
    print(f"Frenet projection of {args.points:,} points onto a {len(lane)}-point lane (one core)")
    print(f"  Lane.frenet (numba + grid):    {t_frenet:.3f} s  {res['frenet_points_per_s'] / 1e6:.1f} M points/s")
    print(f"  cKDTree nearest vertex only:   {t_kd:.3f} s  ({res['speedup_vs_kdtree']:.1f}x slower)")
    print(f"  brute-force numpy (scaled):    {t_brute:.1f} s  ({res['speedup_vs_bruteforce']:.0f}x slower)")
    print(f"  first call (JIT load + grid):  {setup:.3f} s")


if __name__ == "__main__":
    main()
