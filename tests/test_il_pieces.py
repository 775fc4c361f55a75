"""Unit tests of the learning core's pieces, with hand-computed numbers."""

import os
import pickle

import numpy as np
import pytest
import torch

from megadagger.il import (
    BetaMixture,
    ConstantSchedule,
    Dataset,
    DatasetError,
    LinearSchedule,
    MLPPolicy,
    PolicyLoadError,
    Status,
    ThresholdGate,
    beta_cut,
    random_truncation,
    resolve_conflicts,
)

K, B, U = Status.KEPT, Status.FILTERED_BETA, Status.FILTERED_UNSAFE


def test_beta_cut_hand_computed():
    assert beta_cut(5, 2, True).tolist() == [K, K, B, B, U]
    assert beta_cut(5, 2, False).tolist() == [K, K, K, B, B]
    # fewer than beta recorded: everything goes
    assert beta_cut(3, 70, True).tolist() == [B, B, U]
    assert beta_cut(0, 70, True).tolist() == []
    assert beta_cut(4, 0, True).tolist() == [K, K, K, U]


def test_random_truncation_keeps_exact_count():
    st = random_truncation(10, 4, np.random.default_rng(0))
    assert (st == K).sum() == 4 and (st == Status.TRUNCATED_RANDOM).sum() == 6


def test_gate_thresholds():
    g = ThresholdGate((0.1, 1.0))
    rng = np.random.default_rng(0)
    e = np.array([0.2, 3.0])
    assert not g.expert_in_control(None, np.array([0.25, 2.5]), e, rng)  # 0.05, 0.5
    assert g.expert_in_control(None, np.array([0.35, 3.0]), e, rng)  # 0.15 > 0.1
    assert g.expert_in_control(None, np.array([0.2, 1.9]), e, rng)  # 1.1 > 1.0
    assert not g.expert_in_control(None, np.array([0.3, 4.0]), e, rng)  # exactly at threshold
    assert g.record(True) and not g.record(False)


def test_dagger_mixture_frequency_and_schedule():
    s = LinearSchedule(1.0, 0.0, 11)
    assert s(0) == 1.0 and s(5) == pytest.approx(0.5) and s(10) == 0.0 and s(50) == 0.0
    mix = BetaMixture(ConstantSchedule(0.3))
    rng = np.random.default_rng(1)
    n = 20000
    hits = sum(mix.expert_in_control(None, np.zeros(2), np.zeros(2), rng) for _ in range(n))
    # binomial std = sqrt(0.3 * 0.7 / n) = 0.0032; 4 sigma
    assert abs(hits / n - 0.3) < 0.013
    assert mix.record(False)  # DAgger labels every visited state


def _resolve(new, old, **kw):
    new_obs, new_s, new_p, new_a = (np.asarray(v, np.float32) for v in new)
    old_obs, old_s, old_p, old_a = (np.asarray(v, np.float32) for v in old)
    return resolve_conflicts(new_obs, new_s, new_p, new_a, old_obs, old_s, old_p, old_a, **kw)


def test_resolver_hand_made_groups():
    # stored: o0=(1,0) o1=(1,0.1) o2=(0,1); new: n0=(1,0.05), n1=(0,1)
    old = ([[1, 0], [1, 0.1], [0, 1]], [0.0, 2.0, 5.0], [1.0, 3.0, 1.0],
           [[10, 0], [11, 0], [12, 0]])
    new = ([[1, 0.05], [0, 1]], [1.0, 5.0], [2.0, 1.0], [[20, 0], [21, 0]])
    r = _resolve(new, old, epsilon=0.95)
    rep = r.report
    # group of n0: {n0, o0, o1}; sigma 1,0,2 -> 0.5,0,1; progress 2,1,3 -> 0.5,0,1
    # omega n0 = 1.0, o0 = 0, o1 = 2 -> o1 wins; its label 11 goes to n0 and o0
    assert rep.new_group.tolist() == [0, 1]
    assert r.new_actions[:, 0].tolist() == [11, 12]
    assert r.old_actions[:, 0].tolist() == [11, 11, 12]
    assert rep.new_omega[0] == pytest.approx(1.0)
    # group of n1: {n1, o2}; equal sigma and progress -> zero ranges -> omega 0 for both ->
    # tie -> the stored sample wins, n1 takes label 12
    assert rep.new_omega[1] == 0.0
    assert rep.new_replaced.tolist() == [0, 1]
    assert rep.new_winner_index.tolist() == [1, 2] and not rep.new_winner_is_new.any()
    assert rep.old_replaced.tolist() == [0]
    assert rep.group_size.tolist() == [3, 2]


def test_resolver_zero_range_keep_option_and_disabled():
    old = ([[0, 1]], [5.0], [1.0], [[12, 0]])
    new = ([[0, 1]], [5.0], [1.0], [[21, 0]])
    assert _resolve(new, old, keep_on_full_tie=True).new_actions[0, 0] == 21
    assert _resolve(new, old, epsilon=1.0).new_actions[0, 0] == 21
    assert _resolve(new, old).new_actions[0, 0] == 12


def test_resolver_overlap_is_partition_by_nearest_new():
    # o0 is similar to both new samples, closer to n1 -> belongs to n1's group only.
    old = ([[1, 0.3]], [0.0], [0.0], [[1, 0]])
    new = ([[1, 0], [1, 0.25]], [1.0, 9.0], [1.0, 9.0], [[2, 0], [3, 0]])
    r = _resolve(new, old, epsilon=0.9)
    # n1 group: {n1, o0}: n1 wins (omega 2 vs 0); n0 is an orphan attached to n1's group
    # via o0; members n1(9,9) o0(0,0) n0(1,1) -> n1 wins; everything becomes 3
    assert r.report.new_group.tolist() == [1, 1]
    assert r.new_actions[:, 0].tolist() == [3, 3] and r.old_actions[0, 0] == 3
    assert r.report.group_size.tolist() == [3]


def test_resolver_blocks_and_screen_do_not_change_results():
    rng = np.random.default_rng(0)
    base = np.zeros((30, 12), np.float32)
    base[:, :4] = rng.standard_normal((30, 4))  # data in a 4-d subspace, plus small noise
    old = base[rng.integers(0, 30, 40000)] + 0.01 * rng.standard_normal((40000, 12))
    new = base[rng.integers(0, 3, 300)] + 0.01 * rng.standard_normal((300, 12))
    args = (new, rng.random(300), rng.random(300), rng.random((300, 2)),
            old, rng.random(40000), rng.random(40000), rng.random((40000, 2)))
    a = resolve_conflicts(*args, epsilon=0.999, block_size=4096, screen_dim=4)
    b = resolve_conflicts(*args, epsilon=0.999, block_size=100000, screen_dim=0)
    assert a.report.screened_rows > 0
    np.testing.assert_array_equal(a.new_actions, b.new_actions)
    np.testing.assert_array_equal(a.old_actions, b.old_actions)
    assert 0 < a.report.num_old_members == b.report.num_old_members < 40000


def test_dataset_load_never_mixes_two_versions_of_a_file_being_replaced(tmp_path):
    """A recording is re-saved (tmp file + os.replace) while a reader polls it, as the drive
    session's tests do: every load must see one whole version, never a footer of one and the
    pages of another (pyarrow given a path may open it twice)."""
    import shutil
    import threading

    versions = []
    for i, n in enumerate((2000, 5000)):
        ds = Dataset(108, 2)
        ds.append(np.random.default_rng(i).random((n, 108)), np.zeros((n, 2)), expert_id=0,
                  rollout_id=0, step=np.arange(n), safety=np.zeros(n), progress=np.zeros(n))
        ds.save(tmp_path / f"v{i}.parquet")
        versions.append(tmp_path / f"v{i}.parquet")
    p = tmp_path / "rec.parquet"
    shutil.copy(versions[0], p)
    stop = threading.Event()

    replaced = []

    def writer() -> None:
        while not stop.is_set():
            shutil.copy(versions[len(replaced) % 2], tmp_path / "rec.tmp")
            os.replace(tmp_path / "rec.tmp", p)
            replaced.append(1)

    t = threading.Thread(target=writer)
    t.start()
    try:
        sizes = {len(Dataset.load(p).column("step")) for _ in range(300)}
    finally:
        stop.set()
        t.join()
    assert sizes <= {2000, 5000}
    assert len(replaced) > 10  # the file really was replaced while it was read


def test_dataset_roundtrip_and_errors(tmp_path):
    ds = Dataset(3, 2, capacity=1)
    for r in range(3):
        ds.append(np.full((2, 3), r), np.ones((2, 2)) * r, expert_id=r, rollout_id=r,
                  step=np.arange(2), safety=np.zeros(2), progress=np.ones(2),
                  status=np.array([0, 2]))
    ds.set_labels(np.array([0]), np.array([[9, 9]]), replaced_by=np.array([4]), at_rollout=2)
    ds.add_rollout({"rollout_id": 0, "outcome": "x"})
    assert ds.training_rows().tolist() == [0, 2, 4]
    p = tmp_path / "d.parquet"
    ds.save(p)
    back = Dataset.load(p)
    for col in ("obs", "action", "original_action", "status", "replaced_by", "expert_id"):
        np.testing.assert_array_equal(back.column(col), ds.column(col))
    assert back.rollouts == ds.rollouts
    (tmp_path / "junk.parquet").write_bytes(b"not parquet at all")
    with pytest.raises(DatasetError, match="junk.parquet"):
        Dataset.load(tmp_path / "junk.parquet")
    import pyarrow as pa
    import pyarrow.parquet as pq
    pq.write_table(pa.table({"a": [1]}), tmp_path / "foreign.parquet")
    with pytest.raises(DatasetError, match="not a megadagger dataset"):
        Dataset.load(tmp_path / "foreign.parquet")


def test_policy_save_load_bit_identical_and_refuses_pickle(tmp_path):
    torch.manual_seed(0)
    pol = MLPPolicy(108, 2, normalization="standardize")
    pol.fit_normalizer(np.random.default_rng(0).random((50, 108)) * 30)
    pol.save(tmp_path / "p")
    back = MLPPolicy.load(tmp_path / "p")
    for (k, v), (k2, v2) in zip(pol.state_dict().items(), back.state_dict().items(), strict=True):
        assert k == k2 and torch.equal(v, v2)
    x = np.random.default_rng(1).random((7, 108)).astype(np.float32)
    np.testing.assert_array_equal(pol.predict(x), back.predict(x))
    assert pol.predict(x[0]).shape == (2,)
    torch.save(pol.state_dict(), tmp_path / "p" / "policy.safetensors")  # zip+pickle inside
    with pytest.raises(PolicyLoadError, match="pickle"):
        MLPPolicy.load(tmp_path / "p")
    (tmp_path / "p" / "policy.safetensors").write_bytes(pickle.dumps({"a": 1}))
    with pytest.raises(PolicyLoadError, match="pickle"):
        MLPPolicy.load(tmp_path / "p")


