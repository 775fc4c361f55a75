"""Cost of the portable numerics mode against the fast path, on the same CPU, one thread.

The mode's variables act only when a process starts (:mod:`megadagger.numerics`), so each mode runs
in its own child process; the two alternate (fast, portable, fast, portable, ...) so that load from
other jobs on the machine hits both alike, and each figure is the best of all its timed repeats
(short windows, so a preempted one is discarded). Per mode:

* **Adam step**: :class:`~megadagger.il.Trainer` on the paper's MLP (108-256-256-2, batch 64), the
  fused round whose products go through MKL's ``sgemm`` -- the training cost;
* **predict, 1 obs** and **predict, 64 obs**: :meth:`MLPPolicy.predict` under ``inference_mode``,
  PyTorch's ``addmm`` -- a driving step's cost with one car and with 64 vector envs;
* **numpy exp+sin**: ``np.exp`` and ``np.sin`` over 10^6 float64 (NumPy's dispatched loops).

Prints the CPU model, the MKL branch each mode ran and the ratio portable / fast (> 1: slower).
Usage: python bench/bench_numerics.py [--rounds 4] [--json]   (about a minute on one free core)
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

CHILD = "--child"


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def measure() -> dict[str, object]:
    """This process's figures (seconds per unit) in the numerics mode it was started in."""
    import numpy as np
    import torch
    from threadpoolctl import threadpool_limits

    from megadagger import numerics
    from megadagger.il import MLPPolicy, Trainer

    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    x = rng.standard_normal((20_000, 108)).astype(np.float32)
    y = rng.standard_normal((20_000, 2)).astype(np.float32)
    out: dict[str, object] = {"mkl_branch": numerics.mkl_branch(),
                              "cpu_capability": torch.backends.cpu.get_cpu_capability()}
    with threadpool_limits(limits=1):
        torch.manual_seed(0)
        tr = Trainer(MLPPolicy(108, 2, (256, 256)), seed=0)
        tr.update(x, y, 10, cache_key=1)  # compile and cache the normalised view once
        out["adam step"] = _best(lambda: tr.update(x, y, 100, cache_key=1), 10) / 100
        policy = tr.policy
        one, many = x[:1], x[:64]
        with torch.inference_mode():
            policy.predict(many)
            out["predict, 1 obs"] = _best(lambda: [policy.predict(one) for _ in range(200)], 10) / 200
            out["predict, 64 obs"] = _best(lambda: [policy.predict(many) for _ in range(100)], 10) / 100
        z = rng.standard_normal(1_000_000)
        out["numpy exp+sin"] = _best(lambda: (np.exp(z), np.sin(z)), 20)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=4, help="child processes per mode")
    ap.add_argument("--json", action="store_true")
    ap.add_argument(CHILD, choices=["fast", "portable"], help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        print(json.dumps(measure()))
        return

    from megadagger import numerics
    from megadagger.experiments.provenance import cpu_model

    base = {k: v for k, v in os.environ.items()
            if k not in numerics.environment("portable") and not k.startswith(numerics.ENV_VAR)}
    runs: dict[str, list[dict]] = {"fast": [], "portable": []}
    for _ in range(a.rounds):
        for mode in runs:
            env = base | numerics.environment(mode)
            r = subprocess.run([sys.executable, __file__, CHILD, mode], env=env, check=True,
                               capture_output=True, text=True)
            runs[mode].append(json.loads(r.stdout.strip().splitlines()[-1]))
    metrics = [k for k in runs["fast"][0] if isinstance(runs["fast"][0][k], float)]
    best = {m: {k: min(r[k] for r in runs[m]) for k in metrics} for m in runs}
    report = {"cpu_model": cpu_model(), "rounds": a.rounds,
              "mkl_branch": {m: runs[m][0]["mkl_branch"] for m in runs},
              "cpu_capability": {m: runs[m][0]["cpu_capability"] for m in runs},
              "seconds": best, "ratio": {k: best["portable"][k] / best["fast"][k] for k in metrics}}
    if a.json:
        print(json.dumps(report, indent=1))
        return
    print(f"CPU: {report['cpu_model']}; MKL branch fast={report['mkl_branch']['fast']}, "
          f"portable={report['mkl_branch']['portable']}; PyTorch capability "
          f"fast={report['cpu_capability']['fast']}, portable={report['cpu_capability']['portable']}"
          f"; best repeat of {a.rounds} alternating rounds per mode, one thread")
    print(f"{'what':<18}{'fast':>12}{'portable':>12}{'portable/fast':>15}")
    for k in metrics:
        f, p = best["fast"][k] * 1e6, best["portable"][k] * 1e6
        print(f"{k:<18}{f:>10.1f}us{p:>10.1f}us{report['ratio'][k]:>14.2f}x")


if __name__ == "__main__":
    main()
