"""Latency of one scan-to-action inference: onnxruntime (exported graph, preprocessing inside)
vs torch (numpy preprocessing + ``MLPPolicy.predict``), both single-threaded, in the same run.

    python bench/bench_onnx.py [--policy DIR] [--beams 1080|1081] [--n 5000] [--json]

Without ``--policy`` a freshly initialised 108-256-256-2 policy (scale normalisation) is used;
latency does not depend on the weights. Also reports the parity (max abs difference).
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
from pathlib import Path

import onnxruntime
import torch

from megadagger.deploy.onnx_export import export_onnx, latency_us, torch_latency_us, verify_onnx
from megadagger.il.policy import MLPPolicy


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", type=Path, default=None, help="policy directory (default: random)")
    ap.add_argument("--beams", type=int, default=1080, choices=(1080, 1081))
    ap.add_argument("--n", type=int, default=5000, help="timed inferences per backend")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()

    if args.policy is None:
        torch.manual_seed(0)
        policy = MLPPolicy(normalization="scale", scale=1 / 30)
    else:
        policy = MLPPolicy.load(args.policy)
    with tempfile.TemporaryDirectory() as tmp:
        path = export_onnx(policy, Path(tmp) / "policy.onnx", input_beams=args.beams).onnx_path
        parity = verify_onnx(path, policy, n_random=1024)
        ort_us = latency_us(path, n=args.n)
        torch_us = torch_latency_us(policy, beams=args.beams, n=args.n)
    res = {
        "beams": args.beams,
        "onnxruntime_us": round(ort_us, 2),
        "torch_us": round(torch_us, 2),
        "torch_over_onnxruntime": round(torch_us / ort_us, 2),
        "parity_max_abs_diff": parity,
        "threads": 1,
        "n": args.n,
        "onnxruntime": onnxruntime.__version__,
        "torch": torch.__version__,
        "cpu": platform.processor() or platform.machine(),
    }
    if args.json:
        print(json.dumps(res))
    else:
        print(f"one {args.beams}-beam scan -> [steer, speed], 1 thread, median of {args.n}:")
        print(f"  onnxruntime {ort_us:8.1f} µs   torch {torch_us:8.1f} µs   "
              f"(torch / onnxruntime = {torch_us / ort_us:.2f})")
        print(f"  parity: max |onnxruntime - torch| = {parity:.2e}")


if __name__ == "__main__":
    main()
