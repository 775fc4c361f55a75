"""One training loop for live and recorded rollouts: a replay (``il.offline.ReplayedRollouts``)
follows the online run's training period and ``skip_update_if_nothing_kept``, checked by hand on
a scripted recording."""

from __future__ import annotations

import math

import numpy as np

from megadagger.il import METHODS, run_training
from megadagger.il.loop import LiveRollouts
from megadagger.il.offline import ReplayedRollouts, run_offline_training

from .rules_tasks import ScriptedTask


def _recording():
    """4 rollouts of 3 steps, experts 0, 1, 0, 1 in turn; expert 1's steps are all unsafe
    (sigma -1), expert 0's safe; everything recorded (no filter)."""
    task = ScriptedTask(3, num_experts=2, sigma=lambda e, t: -1.0 if e == 1 else 1.0)
    cfg = METHODS["bc"].with_(updates_per_round=2, hidden=(4,), experts="round_robin")
    rec = run_training(task, cfg, 4, seed=0).dataset
    assert rec.column("expert_id").tolist() == [0] * 3 + [1] * 3 + [0] * 3 + [1] * 3
    return rec


def _trained(history) -> list[bool]:
    return [not math.isnan(h["loss"]) for h in history]


def test_a_replay_trains_on_the_online_period():
    rec = _recording()
    base = dict(updates_per_round=2, hidden=(4,), use_filter=False, train_every="iteration")
    # one expert learnt from (experts: single): an iteration is one rollout, as online
    single = METHODS["hg-dagger-filter"].with_(**base)
    assert single.experts == "single"
    assert _trained(run_offline_training(rec, single, seed=0).history) == [True] * 4
    # all experts in turn: an iteration is one rollout per recorded expert (2)
    rr = METHODS["mega-dagger"].with_(**base)
    assert _trained(run_offline_training(rec, rr, seed=0).history) == [False, True, False, True]
    # an explicit period still wins
    assert _trained(run_offline_training(rec, single, seed=0, period=4).history) \
        == [False, False, False, True]


def test_a_replay_skips_the_update_after_a_rollout_that_kept_nothing():
    rec = _recording()
    cfg = METHODS["hg-dagger-filter"].with_(updates_per_round=2, hidden=(4,))  # filter on
    res = run_offline_training(rec, cfg, seed=0)
    assert [h["num_kept"] for h in res.history] == [3, 0, 3, 0]  # expert 1: all unsafe
    assert _trained(res.history) == [True] * 4  # D still holds rollout 0's samples
    skip = run_offline_training(rec, cfg.with_(skip_update_if_nothing_kept=True), seed=0)
    assert _trained(skip.history) == [True, False, True, False]
    assert skip.history[0]["loss"] == res.history[0]["loss"]  # same start, same first update


def test_the_sources_feed_one_loop():
    """``run_training`` with a task, with ``LiveRollouts(task)`` and a replay give the records of
    the same loop; the replay's length is the recording's."""
    rec = _recording()
    task = ScriptedTask(3, num_experts=2)
    cfg = METHODS["bc"].with_(updates_per_round=2, hidden=(4,), experts="round_robin")
    a = run_training(task, cfg, 2, seed=1)
    b = run_training(LiveRollouts(ScriptedTask(3, num_experts=2)), cfg, 2, seed=1)
    assert [h["loss"] for h in a.history] == [h["loss"] for h in b.history]
    np.testing.assert_array_equal(a.dataset.column("action"), b.dataset.column("action"))
    src = ReplayedRollouts(rec)
    assert (src.num_rollouts, src.num_experts) == (4, 2)
    res = run_training(src, cfg, seed=0)
    assert res.rollouts_done == 4 and res.policy.train_config["offline"] is True
    assert [r["recorded_rollout_id"] for r in res.dataset.rollouts] == [0, 1, 2, 3]


def test_a_replay_logs_its_own_counts_not_the_recordings():
    """A replay holds only the labelled samples, so its log says none is unlabelled, whatever
    the recording's rollout records counted (a ThriftyDAgger run logs its novice's own steps)."""
    rec = _recording()
    for r in rec.rollouts:
        r["num_not_labelled"] = 7
    res = run_offline_training(rec, METHODS["bc"].with_(updates_per_round=1, hidden=(4,)), seed=0)
    assert [(h["num_recorded"], h["num_not_labelled"]) for h in res.history] == [(3, 0)] * 4
