"""One full MEGA-DAgger training run on the racing task, on one core, with where the time goes.

The paper's setup: 5 imperfect experts (P(U) = 0.5, seeds 5392, 6313, 5065, 7682, 4864), 1000
rollouts of the overtaking scenario, 1000 Adam steps per training round (every iteration of 5
rollouts). Reference: the authors' stack (f1tenth_gym + per-step Python planner + training after
every rollout) is estimated at about 30 minutes for such a run (simulation + training).

Time is attributed by wrapping, in this script only, the calls of one run:
  simulation  RacingTask.reset + the scenario step (world, LiDAR, Frenet, CBF distances)
  expert      LaneSwitcher planning (``task.expert_action``)
  novice      MLPPolicy.predict during rollouts (gate comparisons)
  resolver    conflict resolution (``resolve_conflicts``)
  training    Trainer.update
  checkpoint  checkpoint writing
  other       the rest (gate, filter, dataset appends, loop overhead)

Usage: python bench/bench_training_run.py [--rollouts 1000] [--track twin-straights]
       [--train-every iteration|rollout] [--json]
Pins the process to one core and one thread (torch, numba).
"""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections import defaultdict  # noqa: E402
from pathlib import Path  # noqa: E402

AUTHORS_ESTIMATE_S = 30 * 60.0


class Timers:
    def __init__(self) -> None:
        self.t: dict[str, float] = defaultdict(float)
        self.n: dict[str, int] = defaultdict(int)

    def wrap(self, key: str, fn):
        t, n = self.t, self.n

        def timed(*a, **kw):
            t0 = time.perf_counter()
            try:
                return fn(*a, **kw)
            finally:
                t[key] += time.perf_counter() - t0
                n[key] += 1

        return timed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rollouts", type=int, default=1000)
    ap.add_argument("--track", default="twin-straights")
    ap.add_argument("--method", default="mega-dagger")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--updates-per-round", type=int, default=1000)
    ap.add_argument("--train-every", choices=("iteration", "rollout"), default="iteration",
                    help="train after every iteration of M rollouts (Algorithm 1) or after every "
                         "rollout (the authors' code, the paper profile)")
    ap.add_argument("--checkpoint-every", type=int, default=100)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    import numpy as np
    import torch

    torch.set_num_threads(1)
    import megadagger.il.loop as loop
    import megadagger.il.merge as merge
    from megadagger.il import METHODS, MLPPolicy, Trainer, run_training
    from megadagger.scenarios import ExpertController, evaluate, make_expert
    from megadagger.scenarios.task import RacingTask
    from megadagger.tracks import load_track

    track = load_track(args.track)
    task = RacingTask(track, p_undesired=0.5)
    # warm the numba kernels (cached on disk after the first run) outside the measurement
    evaluate(ExpertController(make_expert(track, 0.5)), track, n=2, seed=99)
    task.reset(0, 0)
    task.expert_action()

    tm = Timers()
    # simulation vs expert: the task's expert planning is LaneSwitcher.plan
    for ex in task.experts:
        ex.plan = tm.wrap("expert", ex.plan)
    task.reset = tm.wrap("simulation", task.reset)
    task.scenario.step = tm.wrap("simulation", task.scenario.step)
    orig_predict = MLPPolicy.predict
    MLPPolicy.predict = tm.wrap("novice", orig_predict)
    orig_update = Trainer.update
    Trainer.update = tm.wrap("training", orig_update)
    merge.resolve_conflicts = tm.wrap("resolver", merge.resolve_conflicts)
    loop.save_checkpoint = tm.wrap("checkpoint", loop.save_checkpoint)

    cfg = METHODS[args.method].with_(updates_per_round=args.updates_per_round,
                                     train_every=args.train_every)
    steps = [0]

    def cb(done, policy, record):
        steps[0] += int(record["num_steps"])

    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        c0 = time.process_time()
        res = run_training(task, cfg, args.rollouts, args.seed, checkpoint_dir=Path(d) / "ck",
                           checkpoint_every=args.checkpoint_every, callback=cb)
        total = time.perf_counter() - t0
        cpu = time.process_time() - c0
    MLPPolicy.predict = orig_predict
    Trainer.update = orig_update

    parts = {k: tm.t[k] for k in ("simulation", "expert", "novice", "resolver", "training",
                                  "checkpoint")}
    parts["other"] = total - sum(parts.values())
    ds = res.dataset
    status = ds.column("status")
    scale = 1000.0 / args.rollouts
    out = {
        "method": args.method, "track": track.name, "rollouts": args.rollouts,
        "updates_per_round": args.updates_per_round, "train_every": args.train_every,
        "total_s": total, "cpu_s": cpu,
        "seconds": parts, "share": {k: v / total for k, v in parts.items()},
        "calls": dict(tm.n), "env_steps": steps[0],
        "samples_recorded": len(ds), "samples_kept": int((status == 0).sum()),
        "samples_relabelled": int((ds.column("relabel") == 1).sum()),
        "extrapolated_1000_s": None,
        "authors_estimate_s": AUTHORS_ESTIMATE_S,
        "machine": f"{platform.processor() or platform.machine()}, 1 core, torch "
                   f"{torch.__version__}, numpy {np.__version__}",
    }
    if args.rollouts != 1000:
        # simulation/expert/novice/other scale with rollouts; training with rounds; the resolver
        # grows with |D| (roughly quadratically in the rollout count)
        lin = sum(parts[k] for k in ("simulation", "expert", "novice", "other", "checkpoint"))
        out["extrapolated_1000_s"] = lin * scale + parts["training"] * scale + \
            parts["resolver"] * scale**2
        out["extrapolation_note"] = ("linear in rollouts for everything but the resolver, "
                                     "quadratic for the resolver (|D| grows linearly)")
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"{args.method} on {track.name}: {args.rollouts} rollouts, {steps[0]} env steps, "
          f"{total:.1f} s on one core, {cpu:.1f} s CPU (authors' stack ~"
          f"{AUTHORS_ESTIMATE_S / 60:.0f} min)")
    for k, v in parts.items():
        print(f"  {k:11s} {v:8.1f} s  {v / total:6.1%}")
    print(f"  samples recorded {len(ds)}, kept {out['samples_kept']}, relabelled "
          f"{out['samples_relabelled']}")
    if out["extrapolated_1000_s"] is not None:
        print(f"  extrapolated to 1000 rollouts: {out['extrapolated_1000_s']:.0f} s "
              f"({out['extrapolation_note']})")


if __name__ == "__main__":
    main()
