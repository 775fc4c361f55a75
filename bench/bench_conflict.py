"""Conflict resolution: 1,000 new samples against 1,000,000 stored (108-d float32), exact.

Reports, measured in the same run: the machine's float32 matmul peak (GFLOP/s, 2048^3), a naive
baseline (one numpy matmul of the full |D_j| x |D| similarity on a subset, scaled), and
resolve_conflicts on (a) isotropic Gaussian data (no structure; the screen cannot help),
(b) structured data (a 12-d subspace plus noise) and (c) real 108-beam LiDAR scans from poses
around the default track, at the paper's epsilon (0.95) and the authors' code value (0.9995), and
on the scans the other similarity measures (centred cosine; the action radius, calibration
included). Memory: the resolver holds one (block, |D_j|) float32 block (64 MB at 16,384 rows).
Usage: python bench/bench_conflict.py [--stored 1000000] [--threads 1] [--json]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from megadagger.il.conflict import resolve_conflicts, unit_rows


def matmul_peak() -> float:
    a = torch.randn(2048, 2048)
    a @ a
    t0 = time.perf_counter()
    for _ in range(3):
        a @ a
    return 2 * 2048**3 * 3 / (time.perf_counter() - t0) / 1e9


def lidar_scans(n: int, m: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Real observations: 108-beam scans (with noise) from random poses near the lanes of the
    default built-in track (lateral offset up to 0.5 m, heading error up to 0.3 rad)."""
    from megadagger.sim.lidar import beam_angles, scan
    from megadagger.tracks import DEFAULT_TRACK, load_track

    track = load_track(DEFAULT_TRACK)
    lane = track.lane(0)

    def poses(k: int) -> np.ndarray:
        s = rng.uniform(0, lane.length, k)
        xy = lane.to_xy(s, rng.uniform(-0.5, 0.5, k))
        i = np.clip(np.searchsorted(lane.s, s) - 1, 0, len(lane.s) - 1)
        return np.column_stack([xy, lane.heading[i] + rng.uniform(-0.3, 0.3, k)])

    ang = beam_angles()[::10]
    old = scan(track.map, poses(n), ang, noise_std=0.01, rng=rng).astype(np.float32)
    new = scan(track.map, poses(m), ang, noise_std=0.01, rng=rng).astype(np.float32)
    return old, new


def run(old: np.ndarray, new: np.ndarray, eps: float, rng: np.random.Generator,
        **kw) -> tuple[float, dict]:
    n, m = old.shape[0], new.shape[0]
    args = (new, rng.random(m), rng.random(m), rng.random((m, 2)),
            old, rng.random(n), rng.random(n), rng.random((n, 2)))
    t0 = time.perf_counter()
    res = resolve_conflicts(*args, epsilon=eps, **kw)
    return time.perf_counter() - t0, res.report.summary() | {
        "screened_rows": res.report.screened_rows}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--stored", type=int, default=1_000_000)
    ap.add_argument("--new", type=int, default=1000)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    n, m, d = a.stored, a.new, 108
    rng = np.random.default_rng(0)
    peak = matmul_peak()
    flops = 2.0 * n * m * d
    iso_old = rng.standard_normal((n, d), dtype=np.float32)
    iso_new = rng.standard_normal((m, d), dtype=np.float32)
    sub = 100_000
    t0 = time.perf_counter()
    s = unit_rows(iso_new) @ unit_rows(iso_old[:sub]).T  # naive: full matrix, then threshold
    np.nonzero(s > 0.95)
    naive = (time.perf_counter() - t0) * n / sub
    del s
    t_iso, rep_iso = run(iso_old, iso_new, 0.95, rng)
    t_iso_ns, _ = run(iso_old, iso_new, 0.95, rng, screen_dim=0)
    basis = rng.standard_normal((12, d)).astype(np.float32)
    st_old = rng.standard_normal((n, 12), dtype=np.float32) @ basis
    st_old += 0.05 * rng.standard_normal((n, d), dtype=np.float32)
    st_new = rng.standard_normal((m, 12), dtype=np.float32) @ basis
    st_new += 0.05 * rng.standard_normal((m, d), dtype=np.float32)
    t_st, rep_st = run(st_old, st_new, 0.95, rng)
    del iso_old, st_old
    sc_old, sc_new = lidar_scans(n, m, rng)
    t_sc, rep_sc = run(sc_old, sc_new, 0.95, rng)
    t_sc_hi, rep_sc_hi = run(sc_old, sc_new, 0.9995, rng)
    # the other similarity measures on the same scans: centred cosine at 0.95, and the action
    # radius with its calibration (5 sources; an infinite tolerance makes every calibration pair
    # agree, so the radius is the largest calibration distance: many similar pairs)
    t_sc_c, rep_sc_c = run(sc_old, sc_new, 0.95, rng, similarity="centred-cosine")
    t_sc_r, rep_sc_r = run(sc_old, sc_new, 0.95, rng, similarity="action-radius",
                           old_source=np.arange(n) % 5, action_tolerance=(np.inf, np.inf))
    out = {
        "stored": n, "new": m, "threads": a.threads, "matmul_peak_gflops": peak,
        "floor_at_peak_s": flops / peak / 1e9, "naive_full_matrix_s": naive,
        "isotropic_s": t_iso, "isotropic_no_screen_s": t_iso_ns,
        "isotropic_fraction_of_peak": flops / peak / 1e9 / t_iso_ns,
        "structured_s": t_st, "structured_report": rep_st, "isotropic_report": rep_iso,
        "speedup_vs_naive_isotropic": naive / min(t_iso, t_iso_ns),
        "speedup_vs_naive_structured": naive / t_st,
        "lidar_scans_eps_0.95_s": t_sc, "lidar_scans_eps_0.9995_s": t_sc_hi,
        "lidar_report_eps_0.95": rep_sc, "lidar_report_eps_0.9995": rep_sc_hi,
        "lidar_scans_centred_cosine_s": t_sc_c, "lidar_report_centred_cosine": rep_sc_c,
        "lidar_scans_action_radius_s": t_sc_r, "lidar_report_action_radius": rep_sc_r,
    }
    if a.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:32s} {v}")


if __name__ == "__main__":
    main()
