"""Adam steps of the paper's MLP (108-256-256-2, batch 64, lr 1e-3) against their arithmetic floor.

Three figures from one run, one thread:

* **floor**: the step's matrix-product FLOPs (forward, weight gradients and the back-propagated
  deltas: 32.7 MFLOP) at the best single-thread fp32 GEMM rate measured in this run (large
  square products through PyTorch's BLAS and NumPy's, whichever is faster);
* **plain PyTorch loop**: ``nn.Sequential``, autograd, ``torch.optim.Adam``, ``mse_loss``, minibatch
  rows drawn with numpy -- what a research script does;
* **megadagger** :class:`~megadagger.il.Trainer` (the fused round: one compiled call per 1000 steps).

Usage: python bench/bench_train.py [--steps 1000] [--repeats 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from megadagger.il import MLPPolicy, Trainer

SIZES = (108, 256, 256, 2)
BATCH = 64


def step_flops(sizes: tuple[int, ...] = SIZES, batch: int = BATCH) -> int:
    """Matrix-product FLOPs of one step: forward + weight gradients + deltas below the top layer."""
    pairs = list(zip(sizes[:-1], sizes[1:], strict=True))
    fwd = sum(2 * batch * a * b for a, b in pairs)
    delta = sum(2 * batch * a * b for a, b in pairs[1:])  # no delta into the input
    return 2 * fwd + delta


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def gemm_peak(repeats: int) -> float:
    """Best single-thread fp32 GEMM rate (FLOP/s) over square sizes, torch and numpy."""
    best = 0.0
    rng = np.random.default_rng(0)
    for n in (512, 1024):
        a = rng.random((n, n), dtype=np.float32)
        b = rng.random((n, n), dtype=np.float32)
        ta, tb = torch.from_numpy(a), torch.from_numpy(b)
        for lhs, rhs in ((ta, tb), (a, b)):  # PyTorch's BLAS, then NumPy's
            lhs @ rhs
            for _ in range(repeats):
                t0 = time.perf_counter()
                lhs @ rhs
                best = max(best, 2 * n**3 / (time.perf_counter() - t0))
    return best


def plain_loop(x: np.ndarray, y: np.ndarray, steps: int) -> float:
    torch.manual_seed(0)
    layers: list[torch.nn.Module] = []
    for i, (a, b) in enumerate(zip(SIZES[:-1], SIZES[1:], strict=True)):
        layers += [torch.nn.Linear(a, b)] + ([torch.nn.ReLU()] if i < len(SIZES) - 2 else [])
    model = torch.nn.Sequential(*layers)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for _ in range(steps):
        idx = rng.choice(x.shape[0], BATCH)
        xb, yb = torch.tensor(x[idx]), torch.tensor(y[idx])
        opt.zero_grad()
        loss = torch.nn.functional.mse_loss(model(xb), yb)
        loss.backward()
        opt.step()
    return time.perf_counter() - t0


def ours(x: np.ndarray, y: np.ndarray, steps: int) -> float:
    torch.manual_seed(0)
    tr = Trainer(MLPPolicy(SIZES[0], SIZES[-1], SIZES[1:-1]), seed=0)
    tr.update(x, y, 10, cache_key=1)  # compile + normalise once (as in training: the view is cached)
    t0 = time.perf_counter()
    tr.update(x, y, steps, cache_key=1)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    x = (rng.random((a.samples, SIZES[0])) * 10).astype(np.float32)
    y = rng.standard_normal((a.samples, SIZES[-1])).astype(np.float32)
    with threadpool_limits(limits=1):
        peak = gemm_peak(a.repeats)
        plain_loop(x, y, 50)
        base = min(plain_loop(x, y, a.steps) for _ in range(a.repeats))
        mine = min(ours(x, y, a.steps) for _ in range(a.repeats))
    floor = step_flops() / peak * a.steps
    k = 1000 / a.steps
    out = {"cpu": cpu_model(), "steps": a.steps, "threads": 1,
           "gemm_peak_gflops": peak / 1e9, "step_mflop": step_flops() / 1e6,
           "floor_s_per_1000": floor * k, "plain_s_per_1000": base * k, "ours_s_per_1000": mine * k,
           "ours_over_floor": mine / floor, "plain_over_floor": base / floor,
           "speedup_vs_plain": base / mine}
    if a.json:
        print(json.dumps(out))
        return
    print(f"CPU: {out['cpu']}, 1 thread; step = {out['step_mflop']:.1f} MFLOP of matrix products")
    print(f"floor (at the best GEMM rate here, {out['gemm_peak_gflops']:.0f} GFLOP/s): "
          f"{out['floor_s_per_1000']:.3f} s / 1000 steps")
    print(f"plain PyTorch loop: {out['plain_s_per_1000']:.3f} s / 1000 steps "
          f"(x{out['plain_over_floor']:.2f} the floor)")
    print(f"megadagger Trainer: {out['ours_s_per_1000']:.3f} s / 1000 steps "
          f"(x{out['ours_over_floor']:.2f} the floor, x{out['speedup_vs_plain']:.2f} faster than "
          "the plain loop)")


if __name__ == "__main__":
    main()
