"""Simulator throughput: megadagger's batched core and Gymnasium env against an in-run baseline.

Cases (as the foundation issue defines them):
  (a) 2 cars, 1080 beams each, RK4, one env          — core stepping API
  (b) 2 cars, only the ego scanned, 108 beams, one env — core stepping API (one core)
  (c) (b) batched over 64 envs on all cores            — core stepping API
  (d) (a) through the Gymnasium env (gymnasium.make)
  scan: microseconds per 1080-beam scan (with noise)
Baseline, measured in the same run: ``upstream_style.UpstreamStyleSim`` (f1tenth_gym's per-car
structure with the same kernels) for (a); upstream's own figures on this machine kind (spec 01)
are printed beside for reference. Also: cold (empty numba cache) and warm start times.

Usage: python bench/bench_sim.py [--json] [--seconds 2]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

UPSTREAM = {"a_steps_per_s": 1837.0, "scan_us": 146.0, "cold_compile_s": 18.7}
SHARED = Path(__file__).resolve().parents[1].parent / "shared"


def _setup():
    """Map and on-track start poses (ego, opponent 2 m ahead) for the benchmark."""
    from megadagger.tracks import DEFAULT_TRACK, OccupancyMap, load_track

    g1 = SHARED / "tracks" / "General1"
    if g1.is_dir():
        track = load_track(g1)
        name = "General1"
    else:
        track = load_track(DEFAULT_TRACK)
        name = DEFAULT_TRACK
    lane = track.lane(0)
    idx = np.linspace(0, len(lane.xy) - 11, 16).astype(int)
    poses = [np.array([[*lane.xy[i], lane.heading[i]], [*lane.xy[i + 10], lane.heading[i + 10]]])
             for i in idx]
    assert isinstance(track.map, OccupancyMap)
    return track, name, poses


def _rate(fn, seconds: float) -> float:
    """Calls per second of ``fn`` over about ``seconds`` (after a warm-up call)."""
    fn()
    n, t0 = 0, time.perf_counter()
    while True:
        fn()
        n += 1
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return n / dt


def _drive(step, reset, poses, steps_per_episode: int = 100):
    """Step function that slowly drives forward and resets every ``steps_per_episode`` steps."""
    state = {"t": 0, "k": 0}

    def call():
        if state["t"] % steps_per_episode == 0:
            reset(poses[state["k"] % len(poses)])
            state["k"] += 1
        step()
        state["t"] += 1

    return call


def bench_world(track, poses, seconds: float) -> dict[str, float]:
    from megadagger.sim import World
    from megadagger.sim.lidar import beam_angles

    out: dict[str, float] = {}
    act1 = np.array([[[0.0, 1.0], [0.0, 1.0]]])
    w = World(track.map, 1, 2, seed=0)
    out["a_steps_per_s"] = _rate(_drive(lambda: w.step(act1), lambda p: w.reset(p), poses), seconds)

    wb = World(track.map, 1, 2, angles=beam_angles()[::10], scanned_agents=[0], seed=0)
    out["b_steps_per_s"] = _rate(_drive(lambda: wb.step(act1), lambda p: wb.reset(p), poses), seconds)

    n = 64
    wc = World(track.map, n, 2, angles=beam_angles()[::10], scanned_agents=[0], seed=0)
    act64 = np.tile(act1, (n, 1, 1))
    batch_poses = [np.stack([poses[(k + i) % len(poses)] for i in range(n)]) for k in range(len(poses))]
    calls = _rate(_drive(lambda: wc.step(act64), lambda p: wc.reset(p), batch_poses), seconds)
    out["c_env_steps_per_s"] = calls * n
    return out


def bench_gym(track, poses, seconds: float) -> float:
    import gymnasium as gym

    import megadagger.sim  # noqa: F401

    env = gym.make("megadagger/F110-v0", track=track, num_agents=2, seed=0)
    act = np.array([[0.0, 1.0], [0.0, 1.0]])
    return _rate(_drive(lambda: env.step(act), lambda p: env.reset(options={"poses": p}), poses), seconds)


def bench_scan(track, poses) -> float:
    from megadagger.sim.lidar import beam_angles, scan

    p = np.concatenate([q[:1] for q in poses] * 20)
    scan(track.map, p[:2], beam_angles(), noise_std=0.01, rng=np.random.default_rng(0))
    t0 = time.perf_counter()
    reps = 5
    for _ in range(reps):
        scan(track.map, p, beam_angles(), noise_std=0.01, rng=np.random.default_rng(0))
    return (time.perf_counter() - t0) / (reps * len(p)) * 1e6


def bench_baseline(track, poses, seconds: float) -> float:
    from upstream_style import UpstreamStyleSim

    sim = UpstreamStyleSim(track.map)
    act = np.array([[0.0, 1.0], [0.0, 1.0]])
    return _rate(_drive(lambda: sim.step(act), sim.reset, poses), seconds)


def start_times() -> dict[str, float]:
    """Seconds for a fresh process to import, build a world and take one step: cold and warm cache."""
    code = (
        "import time; t=time.perf_counter(); import numpy as np; from megadagger.sim import World;"
        "from megadagger.tracks import OccupancyMap;"
        "m=OccupancyMap(np.pad(np.zeros((60,60),bool),2,constant_values=True),0.1);"
        "w=World(m,1,2); w.reset(np.array([[3,3,0],[4,4,0]])); w.step(np.zeros((1,2,2)));"
        "print(time.perf_counter()-t)"
    )
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        times = [float(subprocess.run([sys.executable, "-c", code], env=env, check=True,
                                      capture_output=True, text=True).stdout.strip().splitlines()[-1])
                 for _ in range(2)]
    return {"cold_start_s": times[0], "warm_start_s": times[1]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--seconds", type=float, default=2.0, help="measuring time per case")
    ap.add_argument("--no-start-times", action="store_true", help="skip the cold/warm start measurement")
    args = ap.parse_args()

    track, name, poses = _setup()
    res: dict[str, object] = {"track": name, "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
                              "date": time.strftime("%Y-%m-%d")}
    res["baseline_a_steps_per_s"] = bench_baseline(track, poses, args.seconds)
    res.update(bench_world(track, poses, args.seconds))
    res["d_gym_steps_per_s"] = bench_gym(track, poses, args.seconds)
    res["scan_us"] = bench_scan(track, poses)
    if not args.no_start_times:
        res.update(start_times())
    res["ratio_a_vs_baseline"] = res["a_steps_per_s"] / res["baseline_a_steps_per_s"]
    res["ratio_a_vs_upstream"] = res["a_steps_per_s"] / UPSTREAM["a_steps_per_s"]
    res["ratio_d_vs_upstream"] = res["d_gym_steps_per_s"] / UPSTREAM["a_steps_per_s"]
    res["ratio_scan_vs_upstream"] = UPSTREAM["scan_us"] / res["scan_us"]
    if args.json:
        print(json.dumps(res, indent=2))
        return
    print(f"track {name}; {res['machine']}; {res['date']}")
    print(f"baseline (upstream-style, this run)   (a) {res['baseline_a_steps_per_s']:10,.0f} steps/s")
    print(f"(a) 2 cars x 1080 beams, RK4, 1 env      {res['a_steps_per_s']:10,.0f} steps/s  "
          f"x{res['ratio_a_vs_baseline']:.2f} vs baseline, x{res['ratio_a_vs_upstream']:.2f} vs upstream 1,837")
    print(f"(b) 2 cars, ego 108 beams, 1 env         {res['b_steps_per_s']:10,.0f} steps/s")
    print(f"(c) (b) x 64 envs, all cores             {res['c_env_steps_per_s']:10,.0f} env-steps/s")
    print(f"(d) (a) through gymnasium.make           {res['d_gym_steps_per_s']:10,.0f} steps/s  "
          f"x{res['ratio_d_vs_upstream']:.2f} vs upstream")
    print(f"one 1080-beam scan                        {res['scan_us']:10.1f} us  "
          f"x{res['ratio_scan_vs_upstream']:.2f} vs upstream 146 us")
    if "cold_start_s" in res:
        print(f"start (import+build+1 step): cold {res['cold_start_s']:.1f} s, warm {res['warm_start_s']:.2f} s "
              f"(upstream cold compile 18.7 s)")


if __name__ == "__main__":
    main()
