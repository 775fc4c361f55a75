"""Resume restores all state, for every method: a run interrupted after k rollouts (at several k,
between and on checkpoints, mid-iteration, before the first checkpoint, and by a real SIGKILL)
and resumed gives the same datasets and weights, bit for bit, as an uninterrupted run.

DAgger's mixture draws and the random-truncation control draw from the run's generator, so they
also check that its state travels in the checkpoint. Small: the toy corridor, 7 rollouts, 20
updates per round, a 16x16 network.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from megadagger.il import METHODS, CorridorTask, run_training
from megadagger.il.dataset import Dataset

N = 7
# all experts in turn, training once per iteration: kills fall inside iterations (see below)
FAST = dict(updates_per_round=20, max_steps=60, hidden=(16, 16), experts="round_robin",
            train_every="iteration")
COLUMNS = ("obs", "action", "original_action", "pose", "expert_id", "rollout_id", "step", "safety",
           "progress", "status", "relabel", "replaced_by", "replaced_at", "expert_in_control")
ALL = ["bc", "dagger", "hg-dagger", "hg-dagger-filter", "hg-dagger-random-trunc", "mega-dagger", "iwr",
       "ensemble-dagger", "thrifty-dagger", "ileed", "ileed-filter"]


def config(name: str):
    cfg = METHODS[name].with_(**FAST)
    if name == "dagger":
        cfg = cfg.with_(mixture_rollouts=N)  # phi 1 -> 0 within the run: many mixed draws
    if name == "hg-dagger-random-trunc":
        cfg = cfg.with_(filter_threshold=0.3)  # the shadow filter fires: truncation draws
    if name in ("iwr", "ensemble-dagger"):
        cfg = cfg.with_(gate_thresholds=(0.5, float("inf")))  # steering only: the novice drives some steps
    if cfg.use_filter or cfg.random_truncation:
        cfg = cfg.with_(filter_beta=5)  # short episodes: keep some samples (and draw which)
    return cfg


def task() -> CorridorTask:
    # frequent undesired behaviour so that the filter, truncation and resolver all act
    return CorridorTask(p_undesired=0.1)


class Killed(Exception):
    pass


def killer(at: int):
    def cb(done, policy, record):
        if done == at:
            raise Killed
    return cb


def assert_same(a, b) -> None:
    for p, q in zip(a.policy.parameters(), b.policy.parameters(), strict=True):
        assert torch.equal(p, q)
    for buf_a, buf_b in zip(a.policy.buffers(), b.policy.buffers(), strict=True):
        assert torch.equal(buf_a, buf_b)
    assert len(a.dataset) == len(b.dataset)
    for col in COLUMNS:
        np.testing.assert_array_equal(a.dataset.column(col), b.dataset.column(col), err_msg=col)
    assert a.dataset.rollouts == b.dataset.rollouts
    assert json.dumps(a.history) == json.dumps(b.history)  # NaN losses compare as text


_REFERENCE: dict[str, object] = {}


def reference(name: str):
    if name not in _REFERENCE:
        _REFERENCE[name] = run_training(task(), config(name), N, seed=3)
    return _REFERENCE[name]


@pytest.mark.parametrize("name", ALL)
def test_resume_after_kills_at_several_points_is_bit_identical(name, tmp_path):
    cfg = config(name)
    ref = reference(name)
    # the run really uses its randomness / its pieces (otherwise the test would prove little)
    st = ref.dataset.column("status")
    if name == "dagger":
        eic = ref.dataset.column("expert_in_control")
        assert eic.any() and not eic.all()
    if name == "hg-dagger-random-trunc":  # some rollouts keep a random part: rng draws
        assert any(0 < h["filter_would_keep"] < h["num_recorded"] for h in ref.history)
    if name == "hg-dagger-filter":
        assert (st != 0).any()
    if name == "mega-dagger":
        assert (ref.dataset.column("replaced_by") >= 0).any()
    if name == "iwr":  # both kinds of sample, so the weighted draws are not uniform
        eic = ref.dataset.column("expert_in_control")
        assert eic.any() and not eic.all()
    if name in ("ensemble-dagger", "thrifty-dagger"):  # the novice asked, and also drove
        eic = ref.dataset.column("expert_in_control")
        assert eic.any() and not eic.all()
        assert all(h["novelty_threshold"] > 0 for h in ref.history[3:])  # set after updates
    if name in ("ileed", "ileed-filter"):  # reliabilities estimated, unequal, weighting draws
        assert all(len(set(h["reliability"])) > 1 for h in ref.history[3:])
    if name == "thrifty-dagger":  # its own steps are logged, not trained on
        assert ((st == 5) == ~ref.dataset.column("expert_in_control")).all()
    # checkpoints every 2 rollouts; kills at 1 (no checkpoint yet), 4 (on a checkpoint: its
    # checkpoint is not written, the run restarts from 2 and replays 3, 4) and 6; with 3 experts
    # and train_every="iteration" these fall inside training iterations
    for kill in (1, 4, 6):
        with pytest.raises(Killed):
            run_training(task(), cfg, N, seed=3, checkpoint_dir=tmp_path, checkpoint_every=2,
                         callback=killer(kill))
    out = run_training(task(), cfg, N, seed=3, checkpoint_dir=tmp_path, checkpoint_every=2)
    assert_same(ref, out)
    assert (tmp_path / "latest").read_text() == f"rollout-{N:07d}"
    # the checkpointed dataset on disk is the same too
    back = Dataset.load(tmp_path / f"rollout-{N:07d}" / "dataset.parquet")
    for col in COLUMNS:
        np.testing.assert_array_equal(back.column(col), ref.dataset.column(col), err_msg=col)


@pytest.mark.parametrize("name", ["dagger", "mega-dagger", "thrifty-dagger"])
def test_resume_with_standardize_normalisation(name, tmp_path):
    # the normaliser is fitted once at the first update and must come back frozen
    cfg = config(name).with_(normalization="standardize", train_every="rollout")
    ref = run_training(task(), cfg, 5, seed=5)
    with pytest.raises(Killed):
        run_training(task(), cfg, 5, seed=5, checkpoint_dir=tmp_path, checkpoint_every=2,
                     callback=killer(3))
    assert_same(ref, run_training(task(), cfg, 5, seed=5, checkpoint_dir=tmp_path,
                                  checkpoint_every=2))


SCRIPT = textwrap.dedent("""
    import os, signal, sys
    from megadagger.il import METHODS, CorridorTask, run_training
    name, out, kill_at = sys.argv[1], sys.argv[2], int(sys.argv[3])
    cfg = METHODS[name].with_(updates_per_round=20, max_steps=60, hidden=(16, 16),
                              experts="round_robin", train_every="iteration")
    if name == "dagger":
        cfg = cfg.with_(mixture_rollouts={n})
    if name == "hg-dagger-random-trunc":
        cfg = cfg.with_(filter_threshold=0.3)
    if name == "iwr":
        cfg = cfg.with_(gate_thresholds=(0.5, float("inf")))  # steering only: the novice drives some steps
    if cfg.use_filter or cfg.random_truncation:
        cfg = cfg.with_(filter_beta=5)
    def cb(done, policy, record):
        if done == kill_at:
            os.kill(os.getpid(), signal.SIGKILL)
    run_training(CorridorTask(p_undesired=0.1), cfg, {n}, seed=3, checkpoint_dir=out,
                 checkpoint_every=1, callback=cb)
""").format(n=N)


@pytest.mark.parametrize("name, kill_at", [("dagger", 4)])
def test_resume_after_sigkill_is_bit_identical(name, kill_at, tmp_path):
    script = tmp_path / "run.py"
    script.write_text(SCRIPT)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "src")}
    proc = subprocess.run([sys.executable, str(script), name, str(tmp_path / "ck"), str(kill_at)],
                          env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    # killed after rollout kill_at ran, before its checkpoint: the latest holds kill_at - 1
    assert (tmp_path / "ck" / "latest").read_text() == f"rollout-{kill_at - 1:07d}"
    out = run_training(task(), config(name), N, seed=3, checkpoint_dir=tmp_path / "ck",
                       checkpoint_every=1)
    assert_same(reference(name), out)


def test_policy_file_whose_header_length_starts_with_0x80_loads(tmp_path):
    # A safetensors file starts with its header length (u64 little-endian). For this network
    # the header is 0x..80 bytes long, so the first byte equals the pickle protocol marker;
    # such files were refused as pickles (the checkpoints of the resume tests above).
    from megadagger.il import MLPPolicy

    torch.manual_seed(0)
    pol = MLPPolicy(10, 2, (16, 16))
    pol.save(tmp_path / "p")
    assert (tmp_path / "p" / "policy.safetensors").read_bytes()[0] == 0x80
    back = MLPPolicy.load(tmp_path / "p")
    for p, q in zip(pol.parameters(), back.parameters(), strict=True):
        assert torch.equal(p, q)
