"""``resolver_overwrite="conflicting"``: only members whose label conflicts with the winner's are
relabelled; members that already agree keep their own labels (conflict.py, step 4)."""

from __future__ import annotations

import numpy as np
import pytest

from megadagger.il.conflict import resolve_conflicts

# (steer, speed) tolerance with binary-exact values, so the boundary case is exact in float32
TOL = (0.125, 1.0)


def _one_group(new_label, old_labels, new_sigma, old_sigma, **kw):
    """One group: a new sample and stored samples with the same observation (cosine 1)."""
    k = len(old_labels)
    return resolve_conflicts(np.ones((1, 3), np.float32), [new_sigma], [0.0],
                             np.atleast_2d(new_label).astype(np.float32),
                             np.ones((k, 3), np.float32), old_sigma, np.zeros(k),
                             np.asarray(old_labels, np.float32).reshape(k, -1), **kw)


def test_only_conflicting_members_take_the_winners_label():
    # the new sample (0.5, 2.0) is the safest, so it wins under omega. Stored labels:
    #   (0.375, 2.5): steer differs by exactly 0.125, speed by 0.5: agrees (the test is "> tol")
    #   (0.0, 2.0): steer differs by 0.5 > 0.125: conflicts
    #   (0.5, 3.5): speed differs by 1.5 > 1.0: conflicts
    #   (0.5625, 2.75): within both tolerances: agrees
    stored = [[0.375, 2.5], [0.0, 2.0], [0.5, 3.5], [0.5625, 2.75]]
    kw = dict(new_label=[0.5, 2.0], old_labels=stored, new_sigma=9.0, old_sigma=[1.0] * 4)
    paper = _one_group(**kw, action_tolerance=TOL)
    assert paper.old_actions.tolist() == [[0.5, 2.0]] * 4
    r = _one_group(**kw, action_tolerance=TOL, overwrite="conflicting")
    assert r.old_actions.tolist() == [[0.375, 2.5], [0.5, 2.0], [0.5, 2.0], [0.5625, 2.75]]
    assert r.new_actions.tolist() == [[0.5, 2.0]]
    assert r.report.old_replaced.tolist() == [1, 2]
    assert r.report.old_winner_is_new.tolist() == [True, True]
    assert r.report.group_size.tolist() == [5]  # the group itself is the paper's


def test_the_new_sample_is_relabelled_only_when_it_conflicts():
    # a stored sample wins (sigma 9); the new label conflicts in steer, so it takes the stored one
    r = _one_group([0.0, 2.0], [[0.5, 2.0]], 1.0, [9.0], action_tolerance=TOL,
                   overwrite="conflicting")
    assert r.new_actions.tolist() == [[0.5, 2.0]] and r.report.new_replaced.tolist() == [0]
    # ... and keeps its own when it agrees
    r = _one_group([0.4375, 2.0], [[0.5, 2.0]], 1.0, [9.0], action_tolerance=TOL,
                   overwrite="conflicting")
    assert r.new_actions.tolist() == [[0.4375, 2.0]] and r.report.new_replaced.size == 0


def test_an_infinite_tolerance_ignores_its_dimension():
    kw = dict(new_label=[0.5, 2.0], old_labels=[[0.5, 9.0]], new_sigma=9.0, old_sigma=[1.0],
              overwrite="conflicting")
    assert _one_group(**kw, action_tolerance=(0.125, 1.0)).old_actions.tolist() == [[0.5, 2.0]]
    assert _one_group(**kw, action_tolerance=(0.125, np.inf)).old_actions.tolist() == [[0.5, 9.0]]


def test_conflicting_with_the_consensus_winner():
    # median of (5, 1, 1.0625, 0, 2) is 1.0625: the consensus winner. With tolerance 0.125, only
    # 5, 0 and 2 conflict with it; 1 keeps its own label
    kw = dict(new_label=[5.0], old_labels=[[1.0], [1.0625], [0.0], [2.0]], new_sigma=9.0,
              old_sigma=[1.0] * 4, winner="consensus", action_tolerance=(0.125,))
    r = _one_group(**kw, overwrite="conflicting")
    assert r.new_actions[:, 0].tolist() == [1.0625]
    assert r.old_actions[:, 0].tolist() == [1.0, 1.0625, 1.0625, 1.0625]


def test_bad_settings_are_named():
    kw = dict(new_label=[0.5, 2.0], old_labels=[[0.0, 2.0]], new_sigma=9.0, old_sigma=[1.0])
    with pytest.raises(ValueError, match="overwrite"):
        _one_group(**kw, action_tolerance=TOL, overwrite="some")
    with pytest.raises(ValueError, match="action_tolerance"):
        _one_group(**kw, overwrite="conflicting")


def test_conflicting_inside_the_loop():
    # three experts in turn, one-hot states (every step groups across rollouts), labels 10,
    # 10.0625 and 30 with sigma 1, 3, 2; tolerance 0.125.
    # rollout 1: 10.0625 (sigma 3) beats the stored 10. "all": 10 -> 10.0625; "conflicting":
    #   the two agree, so 10 stays.
    # rollout 2: the stored 10.0625 (sigma 3) beats the new 30, which conflicts and takes 10.0625;
    #   "all" also rewrites the stored 10, "conflicting" leaves it.
    from megadagger.il import METHODS, MethodConfigError, run_training

    from .rules_tasks import ScriptedTask

    task = ScriptedTask(3, num_experts=3, label=lambda e, t: (10.0, 10.0625, 30.0)[e],
                        sigma=lambda e, t: (1.0, 3.0, 2.0)[e])
    cfg = METHODS["mega-dagger"].with_(updates_per_round=1, hidden=(8,), control="expert",
                                       experts="round_robin", gate_thresholds=(0.125, 0.125))
    got = {w: run_training(task, cfg.with_(resolver_overwrite=w), 3, seed=0).dataset.column("action")[:, 0]
           for w in ("all", "conflicting")}
    assert got["all"].tolist() == [10.0625] * 9
    assert got["conflicting"].tolist() == [10.0] * 3 + [10.0625] * 6
    with pytest.raises(MethodConfigError, match="resolver_overwrite"):
        cfg.with_(resolver_overwrite="some")
    with pytest.raises(MethodConfigError, match="resolver_rule"):
        cfg.with_(resolver_rule="authors", resolver_overwrite="conflicting", epsilon=0.95)


def test_the_option_is_left_out_of_unit_ids_at_its_default():
    from megadagger.experiments.protocol import TrainingSpec
    from megadagger.experiments.runner import _LATE_DEFAULTS

    assert _LATE_DEFAULTS["training"]["resolver_overwrite"] == TrainingSpec().resolver_overwrite == "all"
