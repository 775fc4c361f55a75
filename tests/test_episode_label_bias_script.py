"""scripts/episode_label_bias.py: a rollout whose labels are offset from the other rollouts' in
the same states gets exactly that offset as its bias; its own samples never count as its
neighbours; the ROC AUC matches a hand count."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "episode_label_bias.py"


def _mod():
    spec = importlib.util.spec_from_file_location("episode_label_bias", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_an_offset_rollout_gets_its_offset_and_the_others_none():
    m = _mod()
    # 5 rollouts through the same 6 states; rollout 3 labels speed 2 units (2.0 m/s) higher
    steps = np.arange(6, dtype=float)
    obs = np.concatenate([np.stack([steps * 10.0, -steps], 1) for _ in range(5)])
    rid = np.repeat(np.arange(5), 6)
    act = np.stack([0.05 * np.tile(steps, 5), 3.0 + np.where(rid == 3, 2.0, 0.0)], 1)
    rolls, bias = m.rollout_label_bias(obs, act, rid, np.array([0.1, 1.0]), k=4)
    assert rolls.tolist() == [0, 1, 2, 3, 4]
    np.testing.assert_allclose(bias[:, 1], [0, 0, 0, 2.0, 0], atol=1e-12)
    np.testing.assert_allclose(bias[:, 0], 0.0, atol=1e-12)


def test_roc_auc_by_hand():
    m = _mod()
    # positives 0.35, 0.8; negatives 0.1, 0.4: pairs (0.35>0.1), (0.8>0.1), (0.8>0.4) win, 1 loses
    assert m.roc_auc(np.array([0.1, 0.4, 0.35, 0.8]), np.array([0, 0, 1, 1], bool)) == 0.75
    assert m.roc_auc(np.array([1.0, 1.0]), np.array([0, 1], bool)) == 0.5  # a tie counts half
    assert np.isnan(m.roc_auc(np.array([1.0, 2.0]), np.array([1, 1], bool)))


def test_a_rollouts_own_samples_are_never_its_neighbours():
    m = _mod()
    # rollout 0: three samples at x = 0 labelled 5; rollouts 1-4: one sample each at x = 1,
    # labelled 0. Rollout 0's nearest samples are its own (distance 0); they must not count.
    obs = np.array([[0.0], [0.0], [0.0], [1.0], [1.0], [1.0], [1.0]])
    act = np.array([[5.0], [5.0], [5.0], [0.0], [0.0], [0.0], [0.0]])
    rid = np.array([0, 0, 0, 1, 2, 3, 4])
    rolls, bias = m.rollout_label_bias(obs, act, rid, np.array([1.0]), k=3, min_neighbours=3)
    np.testing.assert_allclose(bias[:, 0], [5.0, 0, 0, 0, 0])
