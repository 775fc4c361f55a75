"""An ensemble novice's training round, its heads one after the other against side by side.

EnsembleDAgger and ThriftyDAgger train K = 5 heads of the paper's MLP (108-256-256-2, batch
64) for 1000 Adam steps each after every rollout, so at the paper's scale their training costs
five times HG-DAgger's. :class:`~megadagger.il.ensemble.EnsembleTrainer` can run the heads'
rounds in threads (``--head-threads`` / ``MEGADAGGER_HEAD_THREADS``), and so can the novelty
pass over every state the novice drove that follows each update. This times one round of every
head, and one novelty pass over ``--novelty-states`` states, with 1 thread (the baseline,
measured in the same run) and with ``--threads`` threads, checks that both give the same
weights and novelties bit for bit, and prints the ratios. With T
threads and K heads the best possible ratio is K / ceil(K / T) (5 heads on 2 threads: x1.67).

Usage: python bench/bench_ensemble_threads.py [--threads 2] [--steps 1000] [--repeats 3]
       [--novelty-states 400000] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import numpy as np
import torch

from megadagger.experiments.provenance import cpu_model
from megadagger.il.ensemble import HEAD_THREADS_ENV, EnsemblePolicy, EnsembleTrainer

SIZES = (108, 256, 256, 2)
HEADS = 5


def one_round(x: np.ndarray, y: np.ndarray, steps: int, threads: int) -> tuple[float, EnsemblePolicy]:
    torch.manual_seed(0)
    pol = EnsemblePolicy(SIZES[0], SIZES[-1], SIZES[1:-1], heads=HEADS)
    tr = EnsembleTrainer(pol, seed=0, threads=threads)
    tr.update(x, y, 10, cache_key=1)  # compile and normalise once, as training caches the view
    t0 = time.perf_counter()
    tr.update(x, y, steps, cache_key=1)
    return time.perf_counter() - t0, pol


def novelty_pass(pol: EnsemblePolicy, states: np.ndarray, threads: int) -> tuple[float, np.ndarray]:
    """One novelty evaluation over ``states`` (the robot-gated methods' threshold pass)."""
    os.environ[HEAD_THREADS_ENV] = str(threads)
    t0 = time.perf_counter()
    d = pol.novelty(states)
    return time.perf_counter() - t0, np.asarray(d)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--novelty-states", type=int, default=400_000)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    x = (rng.random((a.samples, SIZES[0])) * 10).astype(np.float32)
    y = rng.standard_normal((a.samples, SIZES[-1])).astype(np.float32)
    serial, threaded = [], []
    for _ in range(a.repeats):  # alternating, so that a change in load hits both alike
        t1, p1 = one_round(x, y, a.steps, 1)
        tt, pt = one_round(x, y, a.steps, a.threads)
        serial.append(t1)
        threaded.append(tt)
        same = all(torch.equal(u, v) for u, v in zip(p1.state_dict().values(),
                                                       pt.state_dict().values(), strict=True))
        if not same:
            raise SystemExit("the threaded round gave other weights than the one-thread round")
    # the novelty threshold's pass over the novice's states (late in a paper-scale run: ~400k)
    pol = one_round(x, y, 10, 1)[1]
    states = np.concatenate([x] * max(1, a.novelty_states // len(x)))[: a.novelty_states]
    nov1, novt = [], []
    for _ in range(a.repeats):
        t1, d1 = novelty_pass(pol, states, 1)
        tt, dt = novelty_pass(pol, states, a.threads)
        nov1.append(t1)
        novt.append(tt)
        if not np.array_equal(d1, dt):
            raise SystemExit("the threaded novelty pass gave other values than the one-thread pass")
    os.environ.pop(HEAD_THREADS_ENV, None)
    out = {"cpu": cpu_model(), "cores": os.cpu_count(), "heads": HEADS, "steps": a.steps,
           "threads": a.threads, "serial_s": min(serial), "threaded_s": min(threaded),
           "speedup": min(serial) / min(threaded),
           "best_possible": HEADS / math.ceil(HEADS / a.threads), "bit_identical": True,
           "novelty_states": len(states), "novelty_serial_s": min(nov1),
           "novelty_threaded_s": min(novt), "novelty_speedup": min(nov1) / min(novt)}
    if a.json:
        print(json.dumps(out))
        return
    print(f"CPU: {out['cpu']} ({out['cores']} cores); {HEADS} heads x {a.steps} Adam steps, "
          f"best of {a.repeats}")
    print(f"one thread (baseline): {out['serial_s']:.3f} s")
    print(f"{a.threads} threads: {out['threaded_s']:.3f} s, x{out['speedup']:.2f} "
          f"(best possible x{out['best_possible']:.2f}); weights bit for bit the same")
    print(f"novelty over {len(states):,} states: one thread {out['novelty_serial_s']:.3f} s, "
          f"{a.threads} threads {out['novelty_threaded_s']:.3f} s, x{out['novelty_speedup']:.2f}; "
          "values bit for bit the same")


if __name__ == "__main__":
    main()
