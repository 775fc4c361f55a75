"""Robot-gated methods (EnsembleDAgger, ThriftyDAgger): the ensemble's disagreement, the novelty
threshold from a target query rate, the gate's query and switch-back rules, the safety score
reaching the gate, the logged-not-trained novice steps, and the ensemble's files.

Every case is hand-made: the expected values are computed here from the rule as documented in
docs/learning.md, not from the code under test.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from megadagger.il import METHODS, CorridorTask, MethodConfigError, run_training
from megadagger.il.collect import collect_rollout
from megadagger.il.data_filter import SafetyFilter
from megadagger.il.dataset import Status
from megadagger.il.ensemble import EnsemblePolicy, ensemble_disagreement, load_any_policy
from megadagger.il.gate import NoveltyGate, novelty_threshold
from megadagger.il.interfaces import StepResult
from megadagger.il.loop import novice_novelty_threshold
from megadagger.il.policy import MLPPolicy, PolicyLoadError

RNG = np.random.default_rng(0)


# ------------------------------------------------------------------ disagreement
def test_disagreement_hand_computed():
    # two heads, one state: actions (0, 0) and (2, 4): population variances 1 and 4 -> 5
    a = np.array([[[0.0, 0.0]], [[2.0, 4.0]]])
    np.testing.assert_allclose(ensemble_disagreement(a), [5.0])
    # three heads on one dimension: 1, 2, 6 -> mean 3, variance (4 + 1 + 9) / 3
    np.testing.assert_allclose(ensemble_disagreement(np.array([[[1.0]], [[2.0]], [[6.0]]])),
                               [14.0 / 3.0])


def test_disagreement_zero_for_identical_heads_positive_for_different():
    torch.manual_seed(1)
    ens = EnsemblePolicy(4, 2, (8, 8), heads=3)
    obs = RNG.normal(size=(20, 4)).astype(np.float32)
    assert np.all(ens.novelty(obs) > 0)  # different initialisations disagree everywhere
    for h in ens.heads[1:]:
        h.load_state_dict(ens.heads[0].state_dict())
    np.testing.assert_array_equal(ens.novelty(obs), np.zeros(20))
    np.testing.assert_allclose(ens.predict(obs), ens.heads[0].predict(obs), rtol=0, atol=1e-6)
    assert ens.novelty(obs[0]) == 0.0 and isinstance(ens.novelty(obs[0]), float)


# ------------------------------------------------------------------ threshold from a target rate
@pytest.mark.parametrize(("n", "rate"), [(100, 0.1), (40, 0.25), (7, 0.5), (10, 0.05)])
def test_threshold_leaves_the_target_fraction_above(n, rate):
    x = RNG.permutation(np.arange(n, dtype=np.float64)) * 0.37 + 1.0  # distinct values
    tau = novelty_threshold(x, rate)
    assert int((x > tau).sum()) == int(np.floor(rate * n))
    assert tau in x  # an observed value


def test_threshold_hand_case():
    x = np.array([0.5, 0.1, 0.9, 0.3, 0.7, 0.2, 1.0, 0.4, 0.8, 0.6])
    assert novelty_threshold(x, 0.3) == 0.7  # 0.8, 0.9 and 1.0 lie above
    assert novelty_threshold(x, 0.1) == 0.9
    assert novelty_threshold(np.zeros(0), 0.1) == 0.0
    with pytest.raises(ValueError, match="rate"):
        novelty_threshold(x, 1.0)


# ------------------------------------------------------------------ the gate
def gate(novelty: list[float], **kw) -> NoveltyGate:
    values = iter(novelty)
    g = NoveltyGate(lambda obs: next(values), (0.1, 1.0), threshold=0.5, **kw)
    g.begin_rollout(0)
    return g


def decide(g: NoveltyGate, novice=(0.0, 0.0), expert=(0.0, 0.0)) -> bool:
    return g.expert_in_control(np.zeros(3), np.asarray(novice), np.asarray(expert), None)


def test_query_fires_only_above_the_novelty_threshold():
    g = gate([0.5, 0.5000001, 0.2, 0.2])
    assert decide(g) is False  # at the threshold: the novice drives
    assert decide(g) is True  # above: it asks
    assert decide(g) is False  # below again and agreeing with the expert: control comes back
    assert decide(g, novice=(0.3, 0.0)) is False  # ThriftyDAgger: no discrepancy test


def test_thrifty_switch_back_needs_agreement():
    g = gate([0.9, 0.1, 0.1, 0.1])
    assert decide(g) is True
    assert decide(g, novice=(0.2, 0.0)) is True  # novelty low, but the novice disagrees: expert
    assert decide(g, novice=(0.0, 1.5)) is True
    assert decide(g, novice=(0.05, 0.5)) is False  # within both thresholds: back to the novice


def test_ensemble_dagger_discrepancy_is_memoryless():
    g = gate([0.1, 0.1, 0.9, 0.1], discrepancy=True)
    assert decide(g, novice=(0.2, 0.0)) is True  # familiar but far from the expert: expert
    assert decide(g, novice=(0.05, 0.0)) is False  # close: the novice, at once
    assert decide(g) is True  # novel
    assert decide(g) is False


def test_risk_test_uses_the_last_safety_score():
    g = gate([0.1] * 5, risk_sigma=0.0)
    assert decide(g) is False  # first step: no sigma yet
    g.observe(0.0)
    assert decide(g) is False  # at the level: not risky
    g.observe(-0.01)
    assert decide(g) is True  # below: the novice asks
    g.observe(0.2)
    assert decide(g) is False
    g.begin_rollout(1)
    g.observe(float("nan"))
    assert decide(g) is False  # a task without sigma: no risk test fires


def test_nan_novelty_or_action_means_the_expert_drives():
    assert decide(gate([float("nan")])) is True
    assert decide(gate([0.1]), novice=(float("nan"), 0.0)) is True


class SigmaTask:
    """One-dimensional stand-in: the state is the step index, sigma follows a script."""

    obs_dim, act_dim, num_experts = 1, 1, 1
    gate_thresholds = (1.0,)

    def __init__(self, sigmas):
        self.sigmas = list(sigmas)

    def reset(self, seed, expert):
        self.t = 0
        return np.zeros(1, np.float32)

    def expert_action(self):
        return np.zeros(1, np.float32)

    def step(self, action, expert_in_control):
        s = self.sigmas[self.t]
        self.t += 1
        return StepResult(np.full(1, self.t, np.float32), self.t == len(self.sigmas),
                          "end" if self.t == len(self.sigmas) else None, s, 1.0)


class Still:
    def predict(self, obs):
        return np.zeros(1, np.float32)


def test_collect_passes_sigma_to_the_gate_and_logs_own_steps():
    # the novice is never novel; sigma dips below 0 after step 2 and recovers after step 3
    task = SigmaTask([1.0, 1.0, -1.0, 1.0, 1.0, 1.0])
    g = NoveltyGate(lambda obs: 0.0, (1.0,), risk_sigma=0.0, threshold=0.5)
    ro = collect_rollout(task, Still(), 0, g, seed=0, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(ro.expert_in_control, [0, 0, 0, 1, 0, 0])
    assert ro.meta["takeovers"] == 1 and ro.meta["expert_steps"] == 1
    # every step is recorded; only the expert's answer is trained on (ThriftyDAgger)
    np.testing.assert_array_equal(ro.status, [Status.NOT_LABELLED] * 3 + [Status.KEPT]
                                  + [Status.NOT_LABELLED] * 2)
    assert (ro.meta["num_recorded"], ro.meta["num_not_labelled"], ro.meta["num_kept"]) == (6, 5, 1)
    # with a cut of the last 2 samples at the rollout's end (the authors-code outcome cut), the
    # count still holds every untrained sample, the cut ones included
    cut = SafetyFilter(-np.inf, 2, False, ("end",))
    ro = collect_rollout(task, Still(), 0, g, seed=0, rng=np.random.default_rng(0), safety_filter=cut)
    assert (ro.status == Status.NOT_LABELLED).sum() == 3 and ro.meta["num_not_labelled"] == 5
    assert ro.meta["num_kept"] == 1
    g.train_on_novice_steps = True  # EnsembleDAgger: the expert labels every visited state
    ro = collect_rollout(task, Still(), 0, g, seed=0, rng=np.random.default_rng(0))
    assert (ro.status == Status.KEPT).all() and ro.meta["num_not_labelled"] == 0


# ------------------------------------------------------------------ the loop
def test_thrifty_run_sets_the_threshold_from_the_novice_states():
    cfg = METHODS["thrifty-dagger"].with_(updates_per_round=20, max_steps=60, hidden=(16, 16),
                                          ensemble_size=3, query_rate=0.2)
    res = run_training(CorridorTask(p_undesired=0.1), cfg, 4, seed=2)
    assert isinstance(res.policy, EnsemblePolicy) and res.policy.num_heads == 3
    ds = res.dataset
    own = ~ds.column("expert_in_control")
    assert own.any()
    nov = res.policy.novelty(np.array(ds.column("obs")[own]))
    tau = res.history[-1]["novelty_threshold"]
    assert tau == novice_novelty_threshold(res.policy, ds, 0.2)
    assert int((nov > tau).sum()) <= int(np.floor(0.2 * nov.size))  # the target rate, at most
    assert int((nov >= tau).sum()) > int(np.floor(0.2 * nov.size))  # and no lower threshold
    # the novice's own steps are logged only; the training view is the expert's answers
    st = ds.column("status")
    assert ((st == Status.NOT_LABELLED) == own).all()
    assert all(h["takeovers"] >= 1 for h in res.history)  # queries are counted as takeovers


def test_novelty_control_needs_an_ensemble():
    with pytest.raises(MethodConfigError, match="ensemble_size"):
        METHODS["thrifty-dagger"].with_(ensemble_size=1)
    with pytest.raises(MethodConfigError, match="query_rate"):
        METHODS["thrifty-dagger"].with_(query_rate=0.0)


# ------------------------------------------------------------------ files
def test_ensemble_files_round_trip_and_load_as_the_mean(tmp_path):
    torch.manual_seed(3)
    ens = EnsemblePolicy(5, 2, (8, 6), heads=4)
    ens.train_config = {"name": "x"}
    ens.save(tmp_path / "p")
    card = json.loads((tmp_path / "p" / "policy.json").read_text())
    assert card["ensemble"] == 4
    back = load_any_policy(tmp_path / "p")
    assert isinstance(back, EnsemblePolicy)
    for p, q in zip(ens.state_dict().values(), back.state_dict().values(), strict=True):
        assert torch.equal(p, q)
    obs = RNG.normal(size=(30, 5)).astype(np.float32)
    mean = MLPPolicy.load(tmp_path / "p")  # evaluation and export: the heads' mean action
    assert type(mean) is MLPPolicy and mean.hidden == (32, 24)
    np.testing.assert_allclose(mean.predict(obs), ens.predict(obs), rtol=0, atol=1e-5)
    np.testing.assert_allclose(ens.predict(obs), np.mean([h.predict(obs) for h in ens.heads], 0),
                               rtol=0, atol=1e-6)


def test_ensemble_load_refuses_a_pickle(tmp_path):
    torch.manual_seed(0)
    EnsemblePolicy(3, 1, (4,), heads=2).save(tmp_path / "p")
    torch.save({"x": torch.zeros(1)}, tmp_path / "p" / "policy.safetensors")
    with pytest.raises(PolicyLoadError, match="safetensors"):
        EnsemblePolicy.load(tmp_path / "p")
    MLPPolicy(3, 1, (4,)).save(tmp_path / "plain")
    with pytest.raises(PolicyLoadError, match="ensemble"):
        EnsemblePolicy.load(tmp_path / "plain")
