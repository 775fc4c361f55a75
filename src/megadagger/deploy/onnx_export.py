"""Export a trained policy to ONNX with the LaserScan preprocessing inside the graph.

The exported graph takes the raw ``ranges`` of a LaserScan, ``(N, input_beams)`` float32 with a
dynamic batch ``N``, and returns the policy's raw ``(N, 2)`` ``[steer rad, speed m/s]``:

1. ``input_beams = num_beams + 1`` (a real Hokuyo's 1081): drop the first beam (the authors);
2. select the observation beams (``offset::step``, ``dim`` of them; default ``[::10]`` -> 108);
3. REP 117 non-finite handling and clipping to ``[0, max_range]`` (NaN, +inf -> max_range;
   -inf -> 0), identical to :func:`megadagger.deploy.drive.preprocess_ranges`;
4. the policy, including its input normaliser.

Speed scaling and limits are *not* in the graph: they are node parameters
(:class:`~megadagger.deploy.drive.DriveConfig`).

Beside ``policy.onnx`` goes ``policy.onnx.json``: the policy card plus the input spec and export
information; the same JSON is stored in the model's metadata (``megadagger.card``).

Exporter: torch's TorchScript-based exporter (``dynamo=False``), opset 17. The torch.export-based
exporter (the default since torch 2.9) needs ``onnxscript``, which is not a dependency; this small
MLP graph is the same either way.
"""

from __future__ import annotations

import io
import json
import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from megadagger.car import LIDAR_MAX_RANGE

from .drive import ObsSpec, preprocess_ranges, spec_from_policy

__all__ = ["EXPORT_FORMAT", "OPSET", "ScanPolicy", "export_onnx", "latency_us",
           "non_finite_parameters", "random_scans", "torch_latency_us", "verify_onnx"]

EXPORT_FORMAT = "megadagger.deploy.onnx"
OPSET = 17
INPUT_NAME, OUTPUT_NAME = "ranges", "action"


class ScanPolicy(nn.Module):
    """Raw ranges ``(N, input_beams)`` -> policy action ``(N, act_dim)``, preprocessing included."""

    def __init__(self, policy: nn.Module, spec: ObsSpec, input_beams: int) -> None:
        super().__init__()
        if input_beams not in spec.input_lengths():
            raise ValueError(f"input_beams must be {spec.num_beams} or {spec.num_beams + 1}, "
                             f"got {input_beams}")
        self.policy = policy
        self.spec = spec
        self.input_beams = int(input_beams)
        cut = spec.raw_slice(self.input_beams)  # a num_beams + 1 scan loses its first beam
        self.start, self.stop, self.step = cut.start, cut.stop, cut.step
        self.max_range = float(spec.max_range)

    def forward(self, ranges: torch.Tensor) -> torch.Tensor:
        x = ranges[:, self.start:self.stop:self.step]
        x = torch.nan_to_num(x, nan=self.max_range, posinf=self.max_range, neginf=0.0)
        x = torch.clamp(x, 0.0, self.max_range)
        return self.policy(x)


@dataclass(frozen=True)
class ExportResult:
    """Where the export went and what it checked."""

    onnx_path: Path
    card_path: Path
    card: dict[str, Any]


def non_finite_parameters(policy: nn.Module) -> dict[str, int]:
    """``{tensor name: count}`` of the NaN/inf entries of a policy's parameters and buffers."""
    out = {}
    for name, t in policy.state_dict().items():
        if t.is_floating_point():
            n = int((~torch.isfinite(t)).sum())
            if n:
                out[name] = n
    return out


def export_onnx(policy: Any, out: str | os.PathLike[str], *, input_beams: int | None = None,
                spec: ObsSpec | None = None, source: str | None = None) -> ExportResult:
    """Export ``policy`` (an ``MLPPolicy``) to ``out`` and write ``<out>.json`` beside it.

    Args:
        policy: the torch policy (moved to CPU, eval mode, not modified).
        out: the ``.onnx`` path (parent created).
        input_beams: length of the raw ``ranges`` the graph takes (1080 or 1081); default
            ``spec.num_beams``.
        spec: observation spec; default from the policy card (the authors' ``[::10]`` of 1080).
        source: a description of where the policy came from, recorded in the card.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    spec = spec or spec_from_policy(policy)
    beams = spec.num_beams if input_beams is None else int(input_beams)
    policy = policy.to("cpu").eval()
    model = ScanPolicy(policy, spec, beams).eval()
    card = {
        "format": EXPORT_FORMAT,
        "version": 1,
        "policy": policy.card(),
        "input": {"name": INPUT_NAME, "shape": ["batch", beams], "dtype": "float32",
                  "units": "m", "drop_first": beams == spec.num_beams + 1,
                  "observation": spec.to_card(),
                  "non_finite": "NaN,+inf -> max_range; -inf -> 0 (REP 117)"},
        "output": {"name": OUTPUT_NAME, "shape": ["batch", policy.act_dim],
                   "order": ["steering_angle (rad)", "speed (m/s)"],
                   "note": "raw policy output; the node applies speed scaling and limits"},
        "export": {"opset": OPSET, "exporter": "torch.onnx (TorchScript)",
                   "torch": torch.__version__, "source": source},
    }
    buf = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(model, (torch.zeros(1, beams),), buf, input_names=[INPUT_NAME],
                          output_names=[OUTPUT_NAME], opset_version=OPSET, dynamo=False,
                          dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}})
    import onnx

    proto = onnx.load_from_string(buf.getvalue())
    for key, val in (("megadagger.card", json.dumps(card)),
                     ("megadagger.num_beams", str(spec.num_beams)),
                     ("megadagger.input_beams", str(beams))):
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, val
    onnx.checker.check_model(proto)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_bytes(proto.SerializeToString())
    os.replace(tmp, out)
    card_path = out.with_name(out.name + ".json")
    card_path.write_text(json.dumps(card, indent=2))
    return ExportResult(out, card_path, card)


def random_scans(n: int, beams: int, *, max_range: float = LIDAR_MAX_RANGE, seed: int = 0) -> np.ndarray:
    """``(n, beams)`` float32 random ranges, log-uniform in ``[0.1, 1.3 max_range]`` m (so both
    near walls and clipped far ranges occur), with about 1 % NaN, 1 % +inf and 0.5 % -inf."""
    rng = np.random.default_rng(seed)
    r = np.exp(rng.uniform(np.log(0.1), np.log(1.3 * max_range), (n, beams))).astype(np.float32)
    bad = rng.random((n, beams))
    r[bad < 0.01] = np.nan
    r[(bad >= 0.01) & (bad < 0.02)] = np.inf
    r[(bad >= 0.02) & (bad < 0.025)] = -np.inf
    return r


def verify_onnx(onnx_path: str | os.PathLike[str], policy: Any, scans: np.ndarray | None = None,
                *, spec: ObsSpec | None = None, n_random: int = 256, seed: int = 0) -> float:
    """Max abs difference between onnxruntime on raw scans and numpy preprocessing + torch.

    NaN when either side gives a non-finite output (NaN or inf) on any scan: such a policy never
    passes a ``diff <= tol`` check (test with ``not diff <= tol``, never ``diff > tol``).

    Args:
        onnx_path: the exported model.
        policy: the torch policy it came from.
        scans: ``(N, B)`` recorded scans (B = the graph's input length) checked besides
            ``n_random`` random scans (with NaN/inf).
    """
    import onnxruntime as ort

    spec = spec or spec_from_policy(policy)
    sess = ort.InferenceSession(os.fspath(onnx_path), providers=["CPUExecutionProvider"])
    beams = sess.get_inputs()[0].shape[-1]
    batches = [random_scans(n_random, beams, max_range=spec.max_range, seed=seed)]
    if scans is not None:
        batches.append(np.asarray(scans, np.float32).reshape(-1, beams))
    worst = 0.0
    for x in batches:
        got = sess.run(None, {INPUT_NAME: x})[0]
        ref = policy.predict(preprocess_ranges(x, spec))
        d = np.abs(np.asarray(got, np.float64) - np.asarray(ref, np.float64))
        if d.size and not np.isfinite(d).all():
            return float("nan")  # a non-finite output on either side is a failed check
        worst = max(worst, float(d.max(initial=0.0)))
    return worst


def latency_us(onnx_path: str | os.PathLike[str], *, n: int = 2000, threads: int = 1,
               warmup: int = 200, seed: int = 0) -> float:
    """Median onnxruntime latency (µs) of one single-scan inference, ``threads`` intra-op."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(os.fspath(onnx_path), sess_options=opts,
                                providers=["CPUExecutionProvider"])
    beams = sess.get_inputs()[0].shape[-1]
    x = random_scans(1, beams, seed=seed)
    for _ in range(warmup):
        sess.run(None, {INPUT_NAME: x})
    times = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter_ns()
        sess.run(None, {INPUT_NAME: x})
        times[i] = time.perf_counter_ns() - t0
    return float(np.median(times) / 1e3)


def torch_latency_us(policy: Any, *, beams: int | None = None, n: int = 2000, threads: int = 1,
                     warmup: int = 200, seed: int = 0, spec: ObsSpec | None = None) -> float:
    """Median latency (µs) of the torch path for one scan: numpy preprocessing + ``predict``
    (``spec``: default from the policy card)."""
    spec = spec or spec_from_policy(policy)
    x = random_scans(1, beams or spec.num_beams, seed=seed)[0]
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        for _ in range(warmup):
            policy.predict(preprocess_ranges(x, spec))
        times = np.empty(n)
        for i in range(n):
            t0 = time.perf_counter_ns()
            policy.predict(preprocess_ranges(x, spec))
            times[i] = time.perf_counter_ns() - t0
    finally:
        torch.set_num_threads(old)
    return float(np.median(times) / 1e3)
