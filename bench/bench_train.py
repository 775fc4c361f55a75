"""Gradient steps per second of the paper's MLP (108-256-256-2, batch 64, Adam 1e-3).

Compares megadagger.il.Trainer with a plain PyTorch loop (numpy index sampling, autograd,
default Adam) measured in the same run. Single thread by default (``--threads``).
Usage: python bench/bench_train.py [--steps 1000] [--threads 1] [--json]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from megadagger.il import MLPPolicy, Trainer


def plain_loop(x: np.ndarray, y: np.ndarray, steps: int) -> float:
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(108, 256), torch.nn.ReLU(),
                                torch.nn.Linear(256, 256), torch.nn.ReLU(),
                                torch.nn.Linear(256, 2))
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for _ in range(steps):
        idx = rng.choice(x.shape[0], 64)
        xb, yb = torch.tensor(x[idx]), torch.tensor(y[idx])
        opt.zero_grad()
        loss = torch.nn.functional.mse_loss(model(xb), yb)
        loss.backward()
        opt.step()
    return time.perf_counter() - t0


def ours(x: np.ndarray, y: np.ndarray, steps: int) -> float:
    torch.manual_seed(0)
    tr = Trainer(MLPPolicy(), seed=0)
    tr.update(x, y, 10, cache_key=1)  # upload once (as in training: the view is cached)
    t0 = time.perf_counter()
    tr.update(x, y, steps, cache_key=1)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    rng = np.random.default_rng(0)
    x = (rng.random((a.samples, 108)) * 10).astype(np.float32)
    y = rng.standard_normal((a.samples, 2)).astype(np.float32)
    plain_loop(x, y, 50)
    base = min(plain_loop(x, y, a.steps) for _ in range(a.repeats))
    mine = min(ours(x, y, a.steps) for _ in range(a.repeats))
    out = {"steps": a.steps, "threads": a.threads, "plain_s_per_1000": base * 1000 / a.steps,
           "ours_s_per_1000": mine * 1000 / a.steps, "plain_steps_per_s": a.steps / base,
           "ours_steps_per_s": a.steps / mine, "speedup": base / mine}
    if a.json:
        print(json.dumps(out))
    else:
        print(f"plain PyTorch loop: {out['plain_s_per_1000']:.3f} s / 1000 steps "
              f"({out['plain_steps_per_s']:.0f} steps/s)")
        print(f"megadagger Trainer: {out['ours_s_per_1000']:.3f} s / 1000 steps "
              f"({out['ours_steps_per_s']:.0f} steps/s)   speedup x{out['speedup']:.2f}")


if __name__ == "__main__":
    main()
