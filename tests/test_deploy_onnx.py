"""ONNX export: preprocessing in the graph, parity with torch, card, CLI."""

from __future__ import annotations

import json

import numpy as np
import onnx
import pytest
import torch
from typer.testing import CliRunner

from megadagger.deploy.drive import OnnxPolicy, ScanError, preprocess_ranges
from megadagger.deploy.onnx_export import export_onnx, latency_us, random_scans, verify_onnx
from megadagger.il.policy import MLPPolicy


@pytest.fixture(scope="module")
def policy():
    torch.manual_seed(3)
    pol = MLPPolicy(normalization="standardize")
    rng = np.random.default_rng(0)
    pol.fit_normalizer(rng.uniform(0.5, 10.0, (500, 108)))  # a non-trivial normaliser
    return pol


@pytest.mark.parametrize("beams", [1080, 1081])
def test_export_parity_and_card(policy, tmp_path, beams):
    res = export_onnx(policy, tmp_path / "p.onnx", input_beams=beams)
    assert res.card_path.name == "p.onnx.json"
    card = json.loads(res.card_path.read_text())
    assert card["input"]["shape"] == ["batch", beams]
    assert card["input"]["drop_first"] is (beams == 1081)
    assert card["policy"]["normalization"] == "standardize"
    meta = {p.key: p.value for p in onnx.load(res.onnx_path).metadata_props}
    assert json.loads(meta["megadagger.card"]) == card
    assert verify_onnx(res.onnx_path, policy) <= 1e-5

    # independent check of the graph's beam selection: only beams 0,10,... (shifted by one for
    # 1081) may influence the output
    sess = OnnxPolicy(res.onnx_path)
    base = np.full(beams, 4.0, np.float32)
    ref = sess(base)
    off = beams - 1080
    unused = base.copy()
    unused[off + 5] = 0.1  # not a selected beam
    np.testing.assert_allclose(sess(unused), ref, atol=0)
    used = base.copy()
    used[off + 10] = 0.1
    assert np.abs(sess(used) - ref).max() > 1e-6
    expected = policy.predict(np.full(108, 4.0, np.float32))
    np.testing.assert_allclose(ref, expected, atol=1e-5)


def test_dynamic_batch_and_input_lengths(policy, tmp_path):
    import onnxruntime as ort

    p1080 = export_onnx(policy, tmp_path / "a.onnx").onnx_path
    sess = ort.InferenceSession(str(p1080))
    x = random_scans(5, 1080, seed=1)
    out = sess.run(None, {"ranges": x})[0]
    assert out.shape == (5, 2)
    np.testing.assert_allclose(out, policy.predict(preprocess_ranges(x)), atol=1e-5)
    # the 1080 graph accepts a 1081 scan through OnnxPolicy (first beam dropped) ...
    scan = random_scans(1, 1081, seed=2)[0]
    np.testing.assert_allclose(OnnxPolicy(p1080)(scan), OnnxPolicy(p1080)(scan[1:]), atol=0)
    # ... a 1081 graph refuses a 1080 scan
    p1081 = export_onnx(policy, tmp_path / "b.onnx", input_beams=1081).onnx_path
    assert OnnxPolicy(p1081).input_lengths == (1081,)
    with pytest.raises(ScanError, match="1080 ranges"):
        OnnxPolicy(p1081)(scan[1:])


def test_export_rejects_bad_input_beams(policy, tmp_path):
    with pytest.raises(ValueError, match="input_beams"):
        export_onnx(policy, tmp_path / "c.onnx", input_beams=1000)


def test_latency_is_the_median_per_call_in_microseconds(policy, tmp_path, monkeypatch):
    """latency_us = median over n timed single-scan runs, in microseconds (not ns, ms, a mean or
    the total)."""
    import time

    import onnxruntime as ort

    path = export_onnx(policy, tmp_path / "d.onnx").onnx_path
    # 1) a scripted clock: the k-th timed run takes k * 1000 ns, k = 1..5 -> the median run is
    #    3000 ns = 3.0 us (the mean would be 3.0 too, so make one run very slow: 1000 us)
    durations = iter([1000, 2000, 3000, 4000, 1_000_000])
    now = [0]
    calls = {"run": 0}
    real_run = ort.InferenceSession.run

    def fake_clock() -> int:
        return now[0]

    def timed_run(self, *a, **kw):
        out = real_run(self, *a, **kw)
        calls["run"] += 1
        if calls["run"] > 2:  # after the 2 warm-up runs every run advances the clock
            now[0] += next(durations)
        return out

    monkeypatch.setattr(time, "perf_counter_ns", fake_clock)
    monkeypatch.setattr(ort.InferenceSession, "run", timed_run)
    assert latency_us(path, n=5, warmup=2) == 3.0  # median 3000 ns (the mean: 202 us)
    assert calls["run"] == 7
    monkeypatch.undo()
    # 2) the real clock: agrees with an independent median of the same session's runs to within
    #    a factor of 10 (a unit slip is a factor of 1000)
    us = latency_us(path, n=50, warmup=5)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    x = random_scans(1, sess.get_inputs()[0].shape[-1])
    name = sess.get_inputs()[0].name
    t = []
    for _ in range(50):
        t0 = time.perf_counter()
        sess.run(None, {name: x})
        t.append(time.perf_counter() - t0)
    ref_us = float(np.median(t)) * 1e6
    assert ref_us / 10 < us < ref_us * 10, (us, ref_us)


def test_onnx_policy_rejects_garbage(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(ValueError, match="bad.onnx"):
        OnnxPolicy(bad)


def test_cli_export(policy, tmp_path):
    from megadagger.cli.main import app

    policy.save(tmp_path / "pol")
    res = CliRunner().invoke(app, ["export", str(tmp_path / "pol"), "--format", "onnx", "--out",
                                   str(tmp_path / "out" / "policy.onnx"), "--input-beams", "1081"])
    assert res.exit_code == 0, res.output
    assert "parity" in res.output and "latency" in res.output
    assert OnnxPolicy(tmp_path / "out" / "policy.onnx").length == 1081
    res = CliRunner().invoke(app, ["export", str(tmp_path / "nope"), "--out",
                                   str(tmp_path / "x.onnx")])
    assert res.exit_code == 1
