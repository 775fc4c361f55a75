"""The authors' released conflict-resolution rule (``resolver_rule: authors``,
megadagger.il.conflict_authors), on hand-made cases whose scores are computed by hand below."""

from __future__ import annotations

import numpy as np
import pytest

from megadagger.il import method_config
from megadagger.il.collect import RolloutData
from megadagger.il.conflict_authors import newest_beats_all
from megadagger.il.dataset import Dataset, Relabel, Status
from megadagger.il.merge import merge_rollout
from megadagger.il.methods import MethodConfigError


def _resolve(new, old, eps=0.999):
    """``new``/``old``: lists of (obs, progress, safety, label)."""
    def cols(rows):
        return (np.array([r[0] for r in rows], np.float32), np.array([r[2] for r in rows], np.float64),
                np.array([r[1] for r in rows], np.float64), np.array([r[3] for r in rows], np.float32))
    o_new, s_new, p_new, a_new = cols(new)
    o_old, s_old, p_old, a_old = cols(old)
    return newest_beats_all(o_new, s_new, p_new, a_new, o_old, s_old, p_old, a_old, epsilon=eps)


def test_the_new_sample_wins_under_the_scripts_normalisation_not_the_correct_one() -> None:
    """Stored A (progress 5, sigma 1) and B (6, 2) are similar to the new sample (5.5, 1.5); C is
    not. Group minima 5 and 1, ranges 1 and 1. The script scores A (5 - 5/1) + (1 - 1/1) = 0,
    B (6 - 5) + (2 - 1) = 2 and the new sample 5.5/1 + 1.5/1 = 7: it beats both. A correct
    min-max would score it (5.5 - 5) + (1.5 - 1) = 1 < 2: B would keep its label."""
    a, b, c = ((1.0, 0.0), 5, 1, (0, 0)), ((1.0, 0.001), 6, 2, (1, 1)), ((0.0, 1.0), 9, 9, (2, 2))
    res = _resolve([((1.0, 0.0005), 5.5, 1.5, (7, 7))], [a, b, c])
    assert res.winner.tolist() == [0, 0, -1]
    assert res.actions.tolist() == [[7, 7], [7, 7], [2, 2]]
    # a win also gives the stored samples the winner's progress and sigma
    assert res.progress.tolist() == [5.5, 5.5, 9] and res.safety.tolist() == [1.5, 1.5, 9]
    assert (res.wins, res.queries) == (1, 1)
    assert res.summary() == {"old_replaced": 2, "new_replaced": 0, "wins": 1, "queries": 1}


def test_a_later_sample_is_compared_with_the_winners_values() -> None:
    """Stored A (0.5, 0.5). New i0 (0.5, 2): progress range 0, so A scores 0.5 - 0.5/0 = -inf and
    i0 +inf: i0 wins and A takes (0.5, 2). New i1 (2, 0.5) against A = (0.5, 2): minima 0.5 and
    0.5, ranges 1.5 and 1.5; A scores (0.5 - 1/3) + (2 - 1/3) = 1.833, i1 2/1.5 + 0.5/1.5 =
    1.667: i1 loses. Against A's own (0.5, 0.5) it would have won (sigma range 0: +inf)."""
    old = [((1.0, 0.0), 0.5, 0.5, (0, 0))]
    new = [((1.0, 0.0), 0.5, 2.0, (1, 1)), ((1.0, 0.0), 2.0, 0.5, (2, 2))]
    res = _resolve(new, old)
    assert res.winner.tolist() == [0]
    assert res.actions.tolist() == [[1, 1]]
    assert (res.wins, res.queries) == (1, 2)


def test_zero_over_zero_never_wins_and_nothing_similar_changes_nothing() -> None:
    """Stored and new sample both (1, 0): progress range 0 gives -inf / +inf, but sigma gives
    0 - 0/0 = NaN and 0/0 = NaN, so both scores are NaN and NaN < NaN is false."""
    res = _resolve([((1.0, 0.0), 1.0, 0.0, (5, 5))], [((1.0, 0.0), 1.0, 0.0, (0, 0))])
    assert res.winner.tolist() == [-1] and res.actions.tolist() == [[0, 0]] and res.queries == 1
    # two new samples similar to each other but to no stored one: a rollout never conflicts with itself
    res = _resolve([((0.0, 1.0), 1.0, 1.0, (5, 5)), ((0.0, 1.0), 9.0, 9.0, (6, 6))], [((1.0, 0.0), 1.0, 1.0, (0, 0))])
    assert res.winner.tolist() == [-1] and res.queries == 0
    # epsilon >= 1 switches the rule off
    res = _resolve([((1.0, 0.0005), 5.5, 1.5, (7, 7))], [((1.0, 0.0), 5, 1, (0, 0))], eps=1.0)
    assert res.winner.tolist() == [-1] and res.queries == 0


def _rollout(obs, actions, progress, safety, status) -> RolloutData:
    k = len(obs)
    return RolloutData(obs=np.array(obs, np.float32), action=np.array(actions, np.float32),
                       safety=np.array(safety, np.float32), progress=np.array(progress, np.float32),
                       step=np.arange(k, dtype=np.int32), expert_in_control=np.array(
                           [s != Status.NOT_LABELLED for s in status]),
                       status=np.array(status, np.int8), meta={"expert_id": 0})


def test_merge_runs_the_rule_before_the_cut_and_keeps_the_winners_values_across_rollouts() -> None:
    """Rollout 1 has a sample the filter cut (FILTERED_BETA) that is similar to stored row 0 and
    beats it: its label overwrites row 0's all the same. A novice step (NOT_LABELLED) similar to
    row 1 is no expert label and changes nothing. In rollout 2 a sample is compared with row 0's
    values as the winner left them (the case of the test above): it loses, where against row 0's
    own recorded values it would have won."""
    cfg = method_config("mega-dagger").with_(resolver_rule="authors", epsilon=0.999)
    rng = np.random.default_rng(0)
    ds = Dataset(2, 2)
    merge_rollout(ds, _rollout([(1, 0), (0, 1)], [(0, 0), (3, 3)], [0.5, 1.0], [0.5, 1.0],
                               [Status.KEPT, Status.KEPT]), cfg, 0, rng)
    merge_rollout(ds, _rollout([(1, 0), (0, 1), (0.7, 0.7)], [(1, 1), (9, 9), (4, 4)], [0.5, 8.0, 1.0],
                               [2.0, 8.0, 1.0], [Status.FILTERED_BETA, Status.NOT_LABELLED, Status.KEPT]),
                  cfg, 1, rng)
    labels = ds.column("action")
    assert labels[0].tolist() == [1, 1]  # the cut sample's label
    assert ds.column("relabel")[0] == Relabel.CONFLICT and ds.column("replaced_by")[0] == 2
    assert labels[1].tolist() == [3, 3]  # a novice step labels nothing
    assert labels[2:].tolist() == [[1, 1], [9, 9], [4, 4]]  # the rollout's own labels stay as recorded
    info = merge_rollout(ds, _rollout([(1, 0)], [(2, 2)], [2.0], [0.5], [Status.KEPT]), cfg, 2, rng)
    assert labels[0].tolist() == [1, 1] and info["queries"] == 1 and info["old_replaced"] == 0


def test_the_rule_needs_the_papers_cosine_and_omega_winner() -> None:
    base = method_config("mega-dagger").with_(resolver_rule="authors")
    assert base.resolver_rule == "authors"
    for kw in ({"similarity": "action-radius"}, {"resolver_winner": "consensus"},
               {"resolver_safety_horizon": 10}):
        with pytest.raises(MethodConfigError, match="resolver_rule"):
            base.with_(**kw)
    with pytest.raises(MethodConfigError, match="resolver_rule"):
        method_config("mega-dagger").with_(resolver_rule="newest")
