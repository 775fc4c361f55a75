"""End-to-end tests of every method on the toy task, and resume == uninterrupted."""

import numpy as np
import pytest
import torch

from megadagger.il import (
    METHODS,
    AlwaysExpert,
    CorridorTask,
    SafetyFilter,
    Status,
    ThresholdGate,
    collect_rollout,
    expert_for_rollout,
    run_training,
)
from megadagger.il.interfaces import StepResult

FAST = dict(updates_per_round=20, max_steps=60, hidden=(32, 32), experts="round_robin")


class ScriptedTask:
    """1-D task with a scripted sigma sequence: hand-checkable filter behaviour."""

    obs_dim, act_dim, num_experts = 1, 1, 1

    def __init__(self, sigmas):
        self.sigmas = sigmas

    def reset(self, seed, expert):
        self.t = 0
        return np.zeros(1, np.float32)

    def expert_action(self):
        return np.array([1.0], np.float32)

    def step(self, action, expert_in_control):
        s = self.sigmas[self.t]
        self.t += 1
        return StepResult(obs=np.full(1, self.t, np.float32), done=self.t == len(self.sigmas),
                          outcome="end" if self.t == len(self.sigmas) else None, safety=s,
                          progress=1.0)


def test_filter_terminates_and_cuts_beta():
    task = ScriptedTask([1, 1, 1, 1, 1, -0.5, 1, 1])
    ro = collect_rollout(task, None, 0, AlwaysExpert(), seed=0, rng=np.random.default_rng(),
                         safety_filter=SafetyFilter(threshold=0.0, beta=2))
    # stops at step 5 (sigma -0.5); 6 recorded; step 5 unsafe, steps 3, 4 beta-cut
    assert ro.meta["num_steps"] == 6 and ro.meta["unsafe_step"] == 5
    assert ro.status.tolist() == [0, 0, 0, Status.FILTERED_BETA, Status.FILTERED_BETA,
                                  Status.FILTERED_UNSAFE]
    # authors' threshold -0.1: -0.05 is not unsafe
    task = ScriptedTask([1, -0.05, 1])
    ro = collect_rollout(task, None, 0, AlwaysExpert(), seed=0, rng=np.random.default_rng(),
                         safety_filter=SafetyFilter(threshold=-0.1, beta=2))
    assert ro.meta["unsafe_step"] is None and (ro.status == 0).all() and len(ro) == 3


def test_shadow_filter_size_for_random_truncation():
    task = ScriptedTask([1, 1, 1, 1, -1, 1, 1])
    ro = collect_rollout(task, None, 0, AlwaysExpert(), seed=0, rng=np.random.default_rng(),
                         shadow_filter=SafetyFilter(beta=2))
    assert len(ro) == 7 and ro.meta["filter_would_keep"] == 2  # 4 before the unsafe one - 2
    # the filter's outcome cut ("end" here, the authors' "after collisions") counts too
    task = ScriptedTask([1, 1, 1, 1, 1])
    cut = SafetyFilter(beta=2, truncate_on_outcomes=("end",))
    real = collect_rollout(task, None, 0, AlwaysExpert(), seed=0, rng=np.random.default_rng(),
                           safety_filter=cut)
    shadow = collect_rollout(task, None, 0, AlwaysExpert(), seed=0, rng=np.random.default_rng(),
                             shadow_filter=cut)
    assert shadow.meta["filter_would_keep"] == int((real.status == Status.KEPT).sum()) == 3


def test_gate_records_only_expert_steps():
    class Novice:
        def predict(self, obs):
            return np.array([1.0 if obs[0] % 2 == 0 else 5.0], np.float32)

    task = ScriptedTask([1.0] * 6)
    ro = collect_rollout(task, Novice(), 0, ThresholdGate((0.5,)), seed=0,
                         rng=np.random.default_rng())
    assert ro.step.tolist() == [1, 3, 5]  # odd obs -> novice says 5, expert 1 -> takeover


def test_expert_schedules():
    rr = [expert_for_rollout(METHODS["mega-dagger"], r, 3) for r in range(6)]
    blocks = [expert_for_rollout(METHODS["mega-dagger"].with_(experts="blocks", expert_block=2),
                                 r, 3) for r in range(7)]
    assert rr == [0, 1, 2, 0, 1, 2] and blocks == [0, 0, 1, 1, 2, 2, 0]


@pytest.mark.parametrize("name", sorted(METHODS))
def test_every_method_has_its_own_signature_on_toy(name):
    """What tells the methods apart: who drives, what is recorded, what the filter, the random
    cut and the resolver leave in the dataset. Each assertion fails for any other method."""
    cfg = METHODS[name].with_(**FAST, train_every="rollout", filter_beta=5)
    if name == "dagger":
        cfg = cfg.with_(mixture_rollouts=6)  # phi = 1, 0.8, ..., 0 within the run
    res = run_training(CorridorTask(p_undesired=0.1), cfg, 6, seed=0)
    h, ds = res.history, res.dataset
    st, rid = ds.column("status"), ds.column("rollout_id")
    assert len(h) == 6 and len(ds) == sum(r["num_recorded"] for r in h)
    assert [r["expert_id"] for r in h] == [0, 1, 2, 0, 1, 2]  # round-robin over 3 experts
    assert h[-1]["dataset_kept"] == ds.training_rows().size == int((st == Status.KEPT).sum())
    filtered = np.isin(st, [Status.FILTERED_UNSAFE, Status.FILTERED_BETA])
    relabelled = ds.column("replaced_by") >= 0
    if name == "bc":  # the expert drives every step, every step is recorded and kept
        assert all(r["expert_steps"] == r["num_steps"] == r["num_recorded"] for r in h)
    if name == "dagger":  # every visited state recorded; the novice drives more and more
        assert all(r["num_recorded"] == r["num_steps"] for r in h)
        assert h[0]["expert_steps"] == h[0]["num_steps"] and h[-1]["expert_steps"] == 0
        assert 0 < sum(r["expert_steps"] for r in h[1:5]) < sum(r["num_steps"] for r in h[1:5])
    if name in ("hg-dagger", "hg-dagger-filter", "hg-dagger-random-trunc", "mega-dagger", "ileed",
                "ileed-filter"):
        # the gate: only expert-driven steps are recorded
        assert all(r["num_recorded"] == r["expert_steps"] for r in h)
        assert ds.column("expert_in_control").all()
    if name in ("hg-dagger-filter", "mega-dagger", "ileed-filter"):  # the filter acted, with beta = 5
        assert filtered.any()
        for r in h:
            mine = st[rid == r["rollout"]]
            if r["unsafe_step"] is not None:
                assert mine[-1] == Status.FILTERED_UNSAFE
                assert (mine[:-1][-5:] == Status.FILTERED_BETA).all()
                assert (mine[:-6] == Status.KEPT).all()
    else:
        assert not filtered.any()
    if name == "hg-dagger-random-trunc":
        assert (st == Status.TRUNCATED_RANDOM).any()
        for r in h:
            assert int((st[rid == r["rollout"]] == Status.KEPT).sum()) == r["filter_would_keep"]
    else:
        assert not (st == Status.TRUNCATED_RANDOM).any()
    assert relabelled.any() == (name == "mega-dagger")
    if name in ("ensemble-dagger", "thrifty-dagger"):  # robot-gated: every step recorded
        assert all(r["num_recorded"] == r["num_steps"] for r in h)
        assert h[0]["expert_steps"] == h[0]["num_steps"]  # no threshold before the first update
        own = ~ds.column("expert_in_control")
        # ThriftyDAgger trains on the expert's answers only, EnsembleDAgger on every state
        assert ((st == Status.NOT_LABELLED) == (own if name == "thrifty-dagger" else False)).all()
        assert all("novelty_threshold" in r for r in h)
    else:
        assert not (st == Status.NOT_LABELLED).any()
    # ILEED-style: every record carries one reliability per expert, the best expert's 1
    assert all(("reliability" in r) == name.startswith("ileed") for r in h)
    if name.startswith("ileed"):
        assert all(len(r["reliability"]) == 3 and max(r["reliability"]) == 1.0 for r in h)
    if name == "mega-dagger":  # a replaced label is the label of a kept sample
        win = ds.column("replaced_by")[relabelled]
        assert (st[win] == Status.KEPT).all() and (st[relabelled] == Status.KEPT).all()
    # the run is deterministic given the seed
    again = run_training(CorridorTask(p_undesired=0.1), cfg, 6, seed=0)
    np.testing.assert_array_equal(again.dataset.column("action"), ds.column("action"))
    for p, q in zip(res.policy.parameters(), again.policy.parameters(), strict=True):
        assert torch.equal(p, q)


# The loop's relabelling is tested with hand-made scripted experts in
# tests/test_rules_learning.py::test_resolver_relabels_inside_the_loop_with_provenance.


def test_resume_is_identical(tmp_path):
    cfg = METHODS["mega-dagger"].with_(**FAST, train_every="rollout")
    full = run_training(CorridorTask(), cfg, 6, seed=4)
    run_training(CorridorTask(), cfg, 3, seed=4, checkpoint_dir=tmp_path, checkpoint_every=3)
    resumed = run_training(CorridorTask(), cfg, 6, seed=4, checkpoint_dir=tmp_path,
                           checkpoint_every=3)
    for p, q in zip(full.policy.parameters(), resumed.policy.parameters(), strict=True):
        assert torch.equal(p, q)
    np.testing.assert_array_equal(full.dataset.column("action"), resumed.dataset.column("action"))
    assert (tmp_path / "latest").read_text() == "rollout-0000006"


def test_resume_refuses_another_configuration(tmp_path):
    cfg = METHODS["hg-dagger"].with_(**FAST, train_every="rollout")
    run_training(CorridorTask(), cfg, 2, seed=1, checkpoint_dir=tmp_path, checkpoint_every=2)
    with pytest.raises(ValueError, match="updates_per_round"):
        run_training(CorridorTask(), cfg.with_(updates_per_round=21), 4, seed=1,
                     checkpoint_dir=tmp_path, checkpoint_every=2)
    with pytest.raises(ValueError, match="seed"):
        run_training(CorridorTask(), cfg, 4, seed=2, checkpoint_dir=tmp_path, checkpoint_every=2)
    with pytest.raises(ValueError, match="more than the 1 asked for"):
        run_training(CorridorTask(), cfg, 1, seed=1, checkpoint_dir=tmp_path, checkpoint_every=1)
    # the device is not part of the identity: the same run may continue elsewhere
    run_training(CorridorTask(), cfg.with_(device="cpu"), 3, seed=1, checkpoint_dir=tmp_path,
                 checkpoint_every=3)
