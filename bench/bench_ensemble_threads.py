"""An ensemble novice's training round, its heads one after the other against side by side.

EnsembleDAgger and ThriftyDAgger train K = 5 heads of the paper's MLP (108-256-256-2, batch
64) for 1000 Adam steps each after every rollout, so at the paper's scale their training costs
five times HG-DAgger's. :class:`~megadagger.il.ensemble.EnsembleTrainer` can run the heads'
rounds in threads (``--head-threads`` / ``MEGADAGGER_HEAD_THREADS``). This times one round of
every head with 1 thread (the baseline, measured in the same run) and with ``--threads``
threads, checks that both give the same weights bit for bit, and prints the ratio. With T
threads and K heads the best possible ratio is K / ceil(K / T) (5 heads on 2 threads: x1.67).

Usage: python bench/bench_ensemble_threads.py [--threads 2] [--steps 1000] [--repeats 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import numpy as np
import torch

from megadagger.il.ensemble import EnsemblePolicy, EnsembleTrainer

SIZES = (108, 256, 256, 2)
HEADS = 5


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or platform.machine()


def one_round(x: np.ndarray, y: np.ndarray, steps: int, threads: int) -> tuple[float, EnsemblePolicy]:
    torch.manual_seed(0)
    pol = EnsemblePolicy(SIZES[0], SIZES[-1], SIZES[1:-1], heads=HEADS)
    tr = EnsembleTrainer(pol, seed=0, threads=threads)
    tr.update(x, y, 10, cache_key=1)  # compile and normalise once, as training caches the view
    t0 = time.perf_counter()
    tr.update(x, y, steps, cache_key=1)
    return time.perf_counter() - t0, pol


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=3)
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
    out = {"cpu": cpu_model(), "cores": os.cpu_count(), "heads": HEADS, "steps": a.steps,
           "threads": a.threads, "serial_s": min(serial), "threaded_s": min(threaded),
           "speedup": min(serial) / min(threaded),
           "best_possible": HEADS / math.ceil(HEADS / a.threads), "bit_identical": True}
    if a.json:
        print(json.dumps(out))
        return
    print(f"CPU: {out['cpu']} ({out['cores']} cores); {HEADS} heads x {a.steps} Adam steps, "
          f"best of {a.repeats}")
    print(f"one thread (baseline): {out['serial_s']:.3f} s")
    print(f"{a.threads} threads: {out['threaded_s']:.3f} s, x{out['speedup']:.2f} "
          f"(best possible x{out['best_possible']:.2f}); weights bit for bit the same")


if __name__ == "__main__":
    main()
