"""The resolver's similarity measures (conflict.SIMILARITIES) on hand-made cases.

The cases are range-scan-like: every feature positive around a common level of 10, so the raw
cosine of any two rows is high, whatever their shape.
"""

import numpy as np
import pytest

from megadagger.il import MethodConfig, MethodConfigError
from megadagger.il.conflict import calibrate_radius, resolve_conflicts, standardized_rows

SHAPE = np.array([1.5, 1.5, 1.5, 1.5, -1.5, -1.5, -1.5, -1.5], np.float32)  # zero mean


def _call(new_obs, new_s, new_a, old_obs, old_s, old_a, **kw):
    m, n = len(new_obs), len(old_obs)
    return resolve_conflicts(
        np.asarray(new_obs, np.float32), np.asarray(new_s, np.float32), np.ones(m, np.float32),
        np.asarray(new_a, np.float32), np.asarray(old_obs, np.float32),
        np.asarray(old_s, np.float32), np.ones(n, np.float32), np.asarray(old_a, np.float32), **kw)


def _left_right():
    """Stored: a "left" scan 10 + SHAPE (label +0.3) and a "right" scan 10 - SHAPE (label -0.3);
    new: a near-duplicate of the right scan (label -0.3). Raw cosine(left, right) =
    2 * 4 * 11.5 * 8.5 / (4 * (11.5^2 + 8.5^2)) = 195.5 / 204.5 = 0.956 > 0.95."""
    left, right = 10 + SHAPE, 10 - SHAPE
    noise = np.array([0.01, -0.01] * 4, np.float32)
    # the left scan has the best safety score, so it wins any group it is in
    return dict(new_obs=[right + noise], new_s=[1.0], new_a=[[-0.3]],
                old_obs=[left, right], old_s=[5.0, 0.0], old_a=[[0.3], [-0.3]])


def test_raw_cosine_groups_scans_of_different_shape():
    case = _left_right()
    left, right = case["old_obs"]
    assert float(left @ right / np.linalg.norm(left) / np.linalg.norm(right)) == \
        pytest.approx(195.5 / 204.5, abs=1e-6)
    r = _call(**case, epsilon=0.95)  # the paper's measure: left and right in one group
    assert r.report.group_size.tolist() == [3]
    assert r.new_actions[0, 0] == pytest.approx(0.3)  # the right turn is taught to go left
    assert r.old_actions[:, 0].tolist() == pytest.approx([0.3, 0.3])


def test_centred_cosine_separates_shapes_and_keeps_near_duplicates():
    r = _call(**_left_right(), epsilon=0.95, similarity="centred-cosine")
    # mean of the stored rows is 10 everywhere: centred rows are +SHAPE, -SHAPE and -SHAPE +
    # noise, so cos(new, right) ~ 1 (grouped) and cos(new, left) ~ -1 (not grouped)
    assert r.report.group_size.tolist() == [2]
    # the one stored member is the right scan (row 1), which takes the new sample's equal label
    assert r.report.num_old_members == 1 and r.report.old_replaced.tolist() == [1]
    assert r.report.group_winner_is_new.tolist() == [True]
    assert r.new_actions[0, 0] == pytest.approx(-0.3)
    assert r.old_actions[:, 0].tolist() == pytest.approx([0.3, -0.3])


def test_centred_cosine_ignores_a_common_offset():
    rng = np.random.default_rng(3)
    old = rng.standard_normal((200, 8)).astype(np.float32)
    new = np.concatenate([old[:5] + 0.01 * rng.standard_normal((5, 8)),
                          rng.standard_normal((5, 8))]).astype(np.float32)
    args = (rng.random(10), np.ones(10), rng.random((10, 2)), rng.random(200), np.ones(200),
            rng.random((200, 2)))

    def run(shift: float, similarity: str):
        return resolve_conflicts(new + shift, *args[:3], old + shift, *args[3:],
                                 epsilon=0.95, similarity=similarity)

    a, b = run(0.0, "centred-cosine"), run(100.0, "centred-cosine")
    np.testing.assert_array_equal(a.report.new_group, b.report.new_group)
    assert a.report.num_old_members == b.report.num_old_members
    assert 5 <= a.report.num_old_members < 50  # the near-duplicates, and few others
    # the raw cosine of the shifted rows is ~1 for every pair: everything is grouped
    assert run(100.0, "cosine").report.num_old_members == 200


def test_standardized_rows_hand_computed():
    old = np.array([[1.0, 5.0], [3.0, 5.0]])
    new = np.array([[2.0, 6.0]])
    o, n = standardized_rows(old, new, scale=True)  # mean (2, 5), std (1, 0 -> 1)
    assert o.tolist() == [[-1.0, 0.0], [1.0, 0.0]] and n.tolist() == [[0.0, 1.0]]
    o, n = standardized_rows(old * 2, new * 2, scale=False)  # mean (4, 10), no scaling
    assert o.tolist() == [[-2.0, 0.0], [2.0, 0.0]] and n.tolist() == [[0.0, 2.0]]


Z = np.array([[0.0], [0.1], [0.2], [1.0], [1.1]], np.float32)
A = np.array([[0.0], [0.0], [0.0], [1.0], [1.0]], np.float32)


def test_calibrate_radius_hand_computed():
    # all 20 ordered pairs (neighbours >= 4): distances 0.1 x6, 0.2 x2 (same label), then 0.8 x2,
    # 0.9 x4, 1.0 x4, 1.1 x2 (labels 1 apart > tolerance 0.5).
    src = np.zeros(5, np.int64)
    # mismatch 0: the first 8 pairs; the radius is the next distance, 0.8 (pairs closer than it)
    assert calibrate_radius(Z, A, src, np.array([0.5]), 0.0) == pytest.approx(0.8, abs=1e-5)
    # mismatch 0.2: F_10 = 2/10 <= 0.2 at d = 0.8, then F_11 = 3/11 > 0.2 -> radius 0.9
    assert calibrate_radius(Z, A, src, np.array([0.5]), 0.2) == pytest.approx(0.9, abs=1e-5)
    # a tolerance above every difference: nothing mismatches, the radius is the largest distance
    assert calibrate_radius(Z, A, src, np.array([2.0]), 0.0) == pytest.approx(1.1, abs=1e-5)
    # even the nearest pairs mismatch: radius 0
    assert calibrate_radius(Z, A * 0 + np.arange(5)[:, None], src, np.array([0.5]), 0.0) == 0.0


def test_calibrate_radius_uses_same_source_pairs_only():
    # a second source at the very same states with the opposite labels: the sources disagree
    # (the resolver's business), which says nothing about which states need different actions
    z = np.concatenate([Z, Z])
    a = np.concatenate([A, 1.0 - A])
    src = np.repeat([0, 1], 5)
    assert calibrate_radius(z, a, src, np.array([0.5]), 0.0) == pytest.approx(0.8, abs=1e-5)


def _two_turns(rng, n_per: int, noise: float):
    """Scans of two kinds (left: 10 + SHAPE, right: 10 - SHAPE), each with small per-row
    variation; left needs steering +0.3, right -0.3 (labels +-0.01 noise); two experts."""
    kind = np.arange(2 * n_per) % 2
    obs = 10 + np.where(kind[:, None] == 0, SHAPE, -SHAPE) + noise * rng.standard_normal((2 * n_per, 8))
    act = np.where(kind == 0, 0.3, -0.3)[:, None] + 0.01 * rng.standard_normal((2 * n_per, 1))
    return obs.astype(np.float32), act.astype(np.float32), kind, (np.arange(2 * n_per) // 2) % 2


def test_action_radius_groups_near_duplicates_not_states_needing_other_actions():
    rng = np.random.default_rng(0)
    old_obs, old_a, old_kind, old_src = _two_turns(rng, 200, 0.3)
    new_obs, new_a, new_kind, _ = _two_turns(rng, 10, 0.3)
    new_obs, new_a = new_obs[new_kind == 1], new_a[new_kind == 1]  # right turns only
    args = (new_obs, rng.random(len(new_obs)), np.ones(len(new_obs)), new_a,
            old_obs, rng.random(400), np.ones(400), old_a)
    raw = resolve_conflicts(*args, epsilon=0.95)
    assert raw.report.num_old_members == 400  # raw cosine: left turns join right-turn groups
    assert (np.sign(raw.old_actions[:, 0]) != np.sign(old_a[:, 0])).any()  # some turn reversed

    r = resolve_conflicts(*args, similarity="action-radius", old_source=old_src,
                          action_tolerance=(0.1,), radius_mismatch=0.05)
    rep = r.report
    # the calibrated radius lies between the spread within a kind and the gap between kinds
    # (standardised: the kinds are ~2 * sqrt(8) = 5.7 apart, rows of one kind ~0.3 * 4 = 1.2)
    assert 0.5 < rep.radius < 5.0
    assert rep.num_old_members > 0  # near-duplicates are grouped ...
    members = np.setdiff1d(np.arange(400), np.flatnonzero(r.old_actions[:, 0] == old_a[:, 0]))
    assert (old_kind[members] == 1).all()  # ... and no left turn was relabelled
    assert (np.sign(r.old_actions[:, 0]) == np.sign(old_a[:, 0])).all()
    assert (r.new_actions[:, 0] < 0).all()
    assert rep.summary()["radius"] == pytest.approx(rep.radius)


def test_action_radius_fixed_radius_and_bad_input():
    case = _left_right()
    # standardised over the two stored rows, left and right are 2 * sqrt(8) = 5.66 apart, the
    # new row is 0.0133 * sqrt(8) / 1.5 ~ 0.019 from the right one
    r = _call(**case, similarity="action-radius", radius=1.0)
    assert r.report.group_size.tolist() == [2] and r.old_actions[:, 0].tolist() == pytest.approx([0.3, -0.3])
    r = _call(**case, similarity="action-radius", radius=6.0)
    assert r.report.group_size.tolist() == [3]
    r = _call(**case, similarity="action-radius", radius=0.0)
    assert r.report.num_groups == 0 and r.report.radius == 0.0
    with pytest.raises(ValueError, match="old_source and action_tolerance"):
        _call(**case, similarity="action-radius")
    with pytest.raises(ValueError, match="similarity = 'dot'"):
        _call(**case, similarity="dot")


def test_method_config_similarity_fields():
    assert MethodConfig().similarity == "cosine"  # the paper's measure is the default
    assert MethodConfig(similarity="action-radius", radius_mismatch=0.1).radius_mismatch == 0.1
    with pytest.raises(MethodConfigError, match="similarity"):
        MethodConfig(similarity="cos")
    with pytest.raises(MethodConfigError, match="radius_mismatch"):
        MethodConfig(radius_mismatch=1.0)


def _stored_members(rep) -> set[int]:
    """Stored rows in some group (all labels distinct: every member but the winner is replaced)."""
    won = rep.group_winner_index[~rep.group_winner_is_new]
    return set(rep.old_replaced.tolist()) | set(won.tolist())


@pytest.mark.parametrize("similarity", ["centred-cosine", "action-radius"])
def test_similar_pairs_match_brute_force(similarity):
    # independent expectation: the stored rows with some new row closer than the radius (or of
    # centred cosine above epsilon), from the definitions with numpy in float64
    rng = np.random.default_rng(1)
    old = (5 + rng.standard_normal((300, 6)) * [1, 2, 3, 1, 1, 0.5]).astype(np.float32)
    new = (old[:20] + 0.4 * rng.standard_normal((20, 6))).astype(np.float32)
    new[10:] += 3.0  # half of them far from every stored row
    mu, sd = old.astype(np.float64).mean(0), old.astype(np.float64).std(0)
    if similarity == "action-radius":
        zo, zn = (old - mu) / sd, (new - mu) / sd
        near = np.sqrt(((zo[:, None, :] - zn[None]) ** 2).sum(-1)).min(1) < 1.0
        kw = dict(radius=1.0)
    else:
        co, cn = old - mu, new - mu
        cos = (co @ cn.T) / np.linalg.norm(co, axis=1)[:, None] / np.linalg.norm(cn, axis=1)
        near = cos.max(1) > 0.95
        kw = dict(epsilon=0.95)
    expected = set(np.flatnonzero(near).tolist())
    assert 10 < len(expected) < 200
    r = resolve_conflicts(new, rng.random(20), rng.random(20), np.arange(20.0)[:, None],
                          old, rng.random(300), rng.random(300), 100 + np.arange(300.0)[:, None],
                          similarity=similarity, **kw)
    assert _stored_members(r.report) == expected
    assert r.report.num_old_members == len(expected)


@pytest.mark.parametrize("step_labels, grouped", [(False, True), (True, False)])
def test_action_radius_inside_the_loop(step_labels, grouped):
    # ScriptedTask: one-hot states e_0..e_3, expert 0 in rollout 0, expert 1 in rollout 1 (its
    # sigma higher, so it wins). Constant labels per expert (10, 20): every same-expert pair of
    # distinct states agrees, the radius is their distance and only the same state groups
    # across experts -> every label becomes 20. Labels that change by 5 per step (> tolerance
    # 1): every same-expert pair of distinct states mismatches -> radius 0, nothing grouped.
    from megadagger.il import METHODS, run_training

    from .rules_tasks import ScriptedTask

    label = (lambda e, t: 10.0 * (e + 1) + 5.0 * t) if step_labels else (lambda e, t: 10.0 * (e + 1))
    task = ScriptedTask(4, num_experts=2, label=label, sigma=lambda e, t: 1.0 + e)
    cfg = METHODS["mega-dagger"].with_(updates_per_round=1, hidden=(8,), control="expert",
                                       similarity="action-radius", gate_thresholds=(1.0, 1.0))
    res = run_training(task, cfg, 2, seed=0)
    got = res.dataset.column("action")[:, 0].tolist()
    rec = res.history[1]["resolver"]
    if grouped:
        assert got == [20.0] * 8
        assert rec["radius"] == pytest.approx(2 ** 0.5 / 0.1875 ** 0.5, rel=1e-5)  # std of 1/4
    else:
        assert got == [10.0, 15.0, 20.0, 25.0, 20.0, 25.0, 30.0, 35.0]
        assert rec["radius"] == 0.0 and rec["groups"] == 0
    # without an action tolerance (no thresholds, no action bounds) the method is refused
    with pytest.raises(ValueError, match="gate_thresholds"):
        run_training(task, cfg.with_(gate_thresholds=None), 2, seed=0)


# ----------------------------------------------------------------------------------- safety horizon
@pytest.mark.parametrize("horizon, expected", [
    (0, [3.0, 2.0, 1.5, 4.0, 1.0]),
    (1, [2.0, 2.0, 1.5, 4.0, 1.0]),  # step 3 is two steps after step 1, step 2 after step 0
    (2, [2.0, 1.5, 1.5, 1.0, 1.0]),
    (9, [1.5, 1.5, 1.5, 1.0, 1.0]),  # never across the rollout boundary
])
def test_safety_ahead_hand_computed(horizon, expected):
    from megadagger.il.merge import safety_ahead

    rid, step, sig = [0, 0, 0, 1, 1], [0, 1, 3, 0, 2], [3.0, 2.0, 1.5, 4.0, 1.0]
    assert safety_ahead(rid, step, sig, horizon).tolist() == expected
    perm = [4, 2, 0, 3, 1]  # any row order gives the same value per row
    got = safety_ahead(np.take(rid, perm), np.take(step, perm), np.take(sig, perm), horizon)
    assert got.tolist() == np.take(expected, perm).tolist()


def test_safety_ahead_ignores_unknown_sigma_unless_all_unknown():
    from megadagger.il.merge import safety_ahead

    assert safety_ahead([0, 0], [0, 1], [np.nan, 2.0], 1).tolist() == [2.0, 2.0]
    got = safety_ahead([0, 0], [0, 1], [1.0, np.nan], 1)
    assert got[0] == 1.0 and np.isnan(got[1])


@pytest.mark.parametrize("misleading, horizon, expected", [
    (0, 0, [10.0, 20.0, 20.0, 20.0, 10.0, 20.0, 20.0, 20.0]),
    (0, 3, [20.0] * 8),
    (1, 0, [20.0, 10.0, 10.0, 10.0, 20.0, 10.0, 10.0, 10.0]),
    (1, 3, [10.0] * 8),
])
def test_safety_horizon_scores_a_label_by_where_it_led(misleading, horizon, expected):
    # ScriptedTask: one-hot states e_0..e_3, so step t of rollout 0 (expert 0, label 10) and of
    # rollout 1 (expert 1, label 20) form one group under the paper's cosine. The `misleading`
    # expert's state at step 0 is the safest (sigma 5) but its next steps are not (0.5); the other
    # has sigma 1 throughout. Scored at the state, the misleading expert wins step 0 and loses
    # the rest; scored over the next 3 steps (min 0.5 < 1), it loses every group. Expert 0's
    # samples are the stored ones, expert 1's the new rollout's, so both sides are exercised.
    from megadagger.il import METHODS, run_training

    from .rules_tasks import ScriptedTask

    task = ScriptedTask(4, num_experts=2,
                        sigma=lambda e, t: (5.0 if t == 0 else 0.5) if e == misleading else 1.0)
    cfg = METHODS["mega-dagger"].with_(updates_per_round=1, hidden=(8,), control="expert",
                                       resolver_safety_horizon=horizon)
    res = run_training(task, cfg, 2, seed=0)
    assert res.dataset.column("action")[:, 0].tolist() == expected


def test_safety_horizon_field_is_checked():
    from megadagger.il import MethodConfig, MethodConfigError

    assert MethodConfig(resolver_safety_horizon=20).resolver_safety_horizon == 20
    for bad in (-1, 2.5, True):
        with pytest.raises(MethodConfigError, match="resolver_safety_horizon"):
            MethodConfig(resolver_safety_horizon=bad)


# ----------------------------------------------------------------------------------- consensus winner
def _one_group(new_label, old_labels, new_sigma, old_sigma, **kw):
    """One group: a new sample and stored samples with the same observation (cosine 1)."""
    obs = np.ones((1, 3), np.float32)
    k = len(old_labels)
    return resolve_conflicts(obs, [new_sigma], [0.0], np.atleast_2d(new_label).astype(np.float32),
                             np.ones((k, 3), np.float32), old_sigma, np.zeros(k),
                             np.asarray(old_labels, np.float32).reshape(k, -1), **kw)


def test_consensus_winner_takes_the_median_member_not_the_safest():
    # labels 5 (new, the safest state) and 1, 1.3, 0, 2 (stored): omega picks 5; the median of
    # (0, 1, 1.3, 2, 5) is 1.3, so consensus picks the stored 1.3 (a mean, 1.86, would pick 2)
    kw = dict(new_label=[5.0], old_labels=[[1.0], [1.3], [0.0], [2.0]], new_sigma=9.0,
              old_sigma=[1.0, 1.0, 1.0, 1.0])
    paper = _one_group(**kw)
    assert paper.new_actions[:, 0].tolist() == [5.0] and paper.old_actions[:, 0].tolist() == [5.0] * 4
    r = _one_group(**kw, winner="consensus")
    assert r.new_actions[:, 0].tolist() == pytest.approx([1.3])
    assert r.old_actions[:, 0].tolist() == pytest.approx([1.3] * 4)
    assert r.report.group_winner_is_new.tolist() == [False] and r.report.group_winner_index.tolist() == [1]


def test_consensus_measures_labels_in_tolerance_units():
    # (steer, speed) labels; median (0.1, 2.2). In tolerance units (0.1 rad, 1 m/s) the distances
    # are 1.0, 0.3 and 3.0, so (0.1, 2.5) wins; in raw units 0.2, 0.3, 0.3, so (0.0, 2.0) wins
    kw = dict(new_label=[0.4, 2.2], old_labels=[[0.0, 2.0], [0.1, 2.5]], new_sigma=9.0,
              old_sigma=[1.0, 1.0], winner="consensus")
    scaled = _one_group(**kw, action_tolerance=(0.1, 1.0))
    assert scaled.new_actions.tolist() == [pytest.approx([0.1, 2.5])]
    raw = _one_group(**kw)
    assert raw.new_actions.tolist() == [pytest.approx([0.0, 2.0])]
    with pytest.raises(ValueError, match="winner"):
        _one_group(**{**kw, "winner": "vote"})


def test_consensus_winner_inside_the_loop():
    # three experts in turn (labels 10, 11, 30; sigma 1, 2, 3), one-hot states, the paper's cosine:
    # every step groups across rollouts. omega: the safest expert's label wins each time, so all
    # end at 30. consensus: rollout 1's pair ties at the median and the stored label (10) wins;
    # rollout 2's group (10, 10, 30) has median 10.
    from megadagger.il import METHODS, run_training

    from .rules_tasks import ScriptedTask

    task = ScriptedTask(3, num_experts=3, label=lambda e, t: (10.0, 11.0, 30.0)[e],
                        sigma=lambda e, t: 1.0 + e)
    cfg = METHODS["mega-dagger"].with_(updates_per_round=1, hidden=(8,), control="expert",
                                       experts="round_robin")
    got = {w: run_training(task, cfg.with_(resolver_winner=w), 3, seed=0).dataset.column("action")[:, 0]
           for w in ("omega", "consensus")}
    assert got["omega"].tolist() == [30.0] * 9
    assert got["consensus"].tolist() == [10.0] * 9
    from megadagger.il import MethodConfigError
    with pytest.raises(MethodConfigError, match="resolver_winner"):
        cfg.with_(resolver_winner="vote")


def test_stored_safety_ahead_computes_only_new_rollouts_and_equals_the_full_pass():
    from megadagger.il.dataset import Dataset
    from megadagger.il.merge import safety_ahead, stored_safety_ahead

    rng = np.random.default_rng(3)
    ds = Dataset(2, 1)

    def add(rollout: int, k: int) -> None:
        ds.append(np.zeros((k, 2), np.float32), np.zeros((k, 1), np.float32), expert_id=0,
                  rollout_id=rollout, step=np.sort(rng.choice(40, k, replace=False)).astype(np.int32),
                  safety=rng.random(k).astype(np.float32), progress=np.zeros(k, np.float32))

    def full(h: int) -> np.ndarray:
        return safety_ahead(ds.column("rollout_id"), ds.column("step"), ds.column("safety"), h)

    calls = []
    import megadagger.il.merge as merge_mod
    real = merge_mod.safety_ahead
    merge_mod.safety_ahead = lambda rid, *a: calls.append(len(rid)) or real(rid, *a)
    try:
        for r, k in enumerate([12, 7, 20]):  # whole new rollouts: only they are computed
            add(r, k)
            assert stored_safety_ahead(ds, 5).tolist() == full(5).tolist()
        assert calls == [12, 7, 20]
        assert stored_safety_ahead(ds, 5) is stored_safety_ahead(ds, 5)  # nothing new: no work
        assert stored_safety_ahead(ds, 9).tolist() == full(9).tolist()  # another horizon: all rows
        assert calls[-1] == 39
        add(1, 5)  # more rows of an earlier rollout (not how a run appends): all rows again
        assert stored_safety_ahead(ds, 9).tolist() == full(9).tolist() and calls[-1] == 44
    finally:
        merge_mod.safety_ahead = real
