"""IWR (Mandlekar et al. 2020): every step kept, own steps with the novice's label, balanced weights.

Hand-made cases: a six-step task whose controller sequence is fixed, the weights of a known mix,
a regression whose optimum is the weighted mean of its targets, and a short run of the method.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from megadagger.il import (
    METHODS,
    CorridorTask,
    Dataset,
    MethodConfigError,
    MLPPolicy,
    StepResult,
    Trainer,
    collect_rollout,
    method_config,
    run_training,
)
from megadagger.il.gate import ControlRule, InterventionGate, ThresholdGate
from megadagger.il.loop import training_weights
from megadagger.il.methods import control_rule
from megadagger.il.trainer import intervention_weights

EXPERT_ACT = np.array([1.0, 2.0], np.float32)
NOVICE_ACT = np.array([-1.0, -2.0], np.float32)


class LineTask:
    """obs = [t]; the expert always commands EXPERT_ACT; ``steps`` steps per episode."""

    obs_dim, act_dim, num_experts = 1, 2, 1

    def __init__(self, steps: int) -> None:
        self.steps, self.t = steps, 0

    def reset(self, seed: int, expert: int) -> np.ndarray:
        self.t = 0
        return np.array([0.0], np.float32)

    def expert_action(self) -> np.ndarray:
        return EXPERT_ACT.copy()

    def step(self, action: np.ndarray, expert_in_control: bool) -> StepResult:
        self.t += 1
        return StepResult(np.array([float(self.t)], np.float32), done=self.t >= self.steps,
                          outcome="end" if self.t >= self.steps else None, safety=1.0, progress=1.0)


class ConstNovice:
    def predict(self, obs: np.ndarray) -> np.ndarray:
        return NOVICE_ACT.copy()


class Sequence(ControlRule):
    """The expert is in control on step t iff ``seq[t]``."""

    def __init__(self, seq: list[bool]) -> None:
        self.seq, self.t = seq, 0

    def begin_rollout(self, rollout_index: int) -> None:
        self.t = 0

    def expert_in_control(self, obs, novice_action, expert_action, rng) -> bool:
        v = self.seq[self.t]
        self.t += 1
        return v


def test_weights_of_a_known_mix() -> None:
    c = np.array([True, False, False, False, True, False])  # 2 interventions, 4 own steps
    w = intervention_weights(c)
    np.testing.assert_allclose(w, [1 / 4, 1 / 8, 1 / 8, 1 / 8, 1 / 4, 1 / 8])
    assert w[c].sum() == pytest.approx(0.5) and w[~c].sum() == pytest.approx(0.5)
    np.testing.assert_allclose(intervention_weights(np.ones(4, bool)), np.full(4, 0.25))
    np.testing.assert_allclose(intervention_weights(np.zeros(5, bool)), np.full(5, 0.2))
    assert intervention_weights(np.zeros(0, bool)).shape == (0,)


def test_every_step_is_kept_and_own_steps_keep_the_novices_label() -> None:
    seq = [False, True, True, False, False, True]
    rule = InterventionGate(Sequence(seq))
    rule.begin_rollout(0)
    ro = collect_rollout(LineTask(6), ConstNovice(), 0, rule, seed=0, rng=np.random.default_rng(0))
    assert len(ro) == 6 and ro.step.tolist() == list(range(6))
    assert ro.expert_in_control.tolist() == seq
    want = np.array([EXPERT_ACT if s else NOVICE_ACT for s in seq])
    np.testing.assert_array_equal(ro.action, want)
    np.testing.assert_array_equal(ro.novice_action, np.tile(NOVICE_ACT, (6, 1)))
    # HG-DAgger's gate with the same decisions keeps only the interventions, expert-labelled
    plain = Sequence(seq)
    ro2 = collect_rollout(LineTask(6), ConstNovice(), 0, plain, seed=0, rng=np.random.default_rng(0))
    assert ro2.step.tolist() == [1, 2, 5]
    np.testing.assert_array_equal(ro2.action, np.tile(EXPERT_ACT, (3, 1)))


def test_the_method_is_the_threshold_gate_with_every_step_kept() -> None:
    cfg = method_config("iwr").with_(gate_thresholds=(0.1, 1.0))
    rule = control_rule(cfg)
    assert isinstance(rule, InterventionGate) and isinstance(rule.rule, ThresholdGate)
    assert rule.record(False) and rule.record(True)
    assert METHODS["iwr"].sample_weights == "intervention" and not METHODS["iwr"].use_filter
    assert METHODS["hg-dagger"].sample_weights == "uniform"
    assert not METHODS["hg-dagger"].record_novice_steps
    with pytest.raises(MethodConfigError, match="record_novice_steps"):
        METHODS["bc"].with_(record_novice_steps=True)
    with pytest.raises(MethodConfigError, match="sample_weights"):
        METHODS["iwr"].with_(sample_weights="inverse")


def _fit(weights: np.ndarray | None, seed: int = 0) -> float:
    """A constant regression: one intervention target 1, nine own targets 0."""
    c = np.array([True] + [False] * 9)
    obs = np.ones((10, 2), np.float32)
    y = c.astype(np.float32)[:, None]
    torch.manual_seed(seed)
    p = MLPPolicy(2, 1, (8,))
    Trainer(p, lr=3e-3, batch_size=64, seed=seed).update(obs, y, 1500, weights=weights)
    return float(p.predict(obs[:1])[0, 0])


def test_weighted_draws_fit_the_weighted_mean() -> None:
    # minimising the weighted MSE gives the weighted mean of the targets: 1/2 with IWR's weights,
    # 1/10 with uniform draws (and 1/82 with the weights inverted)
    c = np.array([True] + [False] * 9)
    assert abs(_fit(intervention_weights(c)) - 0.5) < 0.15
    assert abs(_fit(None) - 0.1) < 0.1


def test_weighted_rounds_are_deterministic_and_checked() -> None:
    obs = np.random.default_rng(0).normal(size=(20, 3)).astype(np.float32)
    y = obs[:, :2] * 0.5
    w = intervention_weights(np.arange(20) % 4 == 0)

    def params(weights):
        torch.manual_seed(1)
        p = MLPPolicy(3, 2, (8,))
        loss = Trainer(p, seed=3).update(obs, y, 20, weights=weights)
        return loss, [t.detach().clone() for t in p.parameters()]

    (la, pa), (lb, pb), (_, pu) = params(w), params(w), params(None)
    assert la == lb and all(torch.equal(a, b) for a, b in zip(pa, pb, strict=True))
    assert not all(torch.equal(a, u) for a, u in zip(pa, pu, strict=True))
    t = Trainer(MLPPolicy(3, 2, (8,)))
    with pytest.raises(ValueError, match="19 weights for 20 samples"):
        t.update(obs, y, 1, weights=w[:19])
    with pytest.raises(ValueError, match="finite"):
        t.update(obs, y, 1, weights=np.zeros(20))


def test_loop_weights_follow_the_training_view() -> None:
    ds = Dataset(1, 1)
    ctrl = np.array([True, False, False, True, False])
    status = np.array([0, 0, 1, 0, 0], np.int8)  # row 2 is not in the training view
    ds.append(np.zeros((5, 1), np.float32), np.zeros((5, 1), np.float32), expert_id=0,
              rollout_id=0, step=np.arange(5), safety=np.ones(5), progress=np.ones(5),
              status=status, expert_in_control=ctrl)
    assert ds.training_rows().tolist() == [0, 1, 3, 4]
    np.testing.assert_allclose(training_weights(METHODS["iwr"], ds), [1 / 4, 1 / 4, 1 / 4, 1 / 4])
    ds2 = Dataset(1, 1)
    ds2.append(np.zeros((4, 1), np.float32), np.zeros((4, 1), np.float32), expert_id=0,
               rollout_id=0, step=np.arange(4), safety=np.ones(4), progress=np.ones(4),
               status=np.zeros(4, np.int8), expert_in_control=np.array([True, False, False, False]))
    np.testing.assert_allclose(training_weights(METHODS["iwr"], ds2), [1 / 2, 1 / 6, 1 / 6, 1 / 6])
    assert training_weights(METHODS["hg-dagger"], ds2) is None


def test_a_run_keeps_own_steps_with_the_novices_label() -> None:
    res = run_training(CorridorTask(num_experts=2, p_undesired=0.3), METHODS["iwr"].with_(updates_per_round=50, gate_thresholds=(1.5, 1.5)), num_rollouts=3,
                       seed=0, checkpoint_dir=None)
    ds = res.dataset
    own = ~ds.column("expert_in_control")
    assert own.any() and (~own).any()
    np.testing.assert_array_equal(ds.column("action")[own], ds.column("novice_action")[own])
    assert not np.allclose(ds.column("action")[~own], ds.column("novice_action")[~own])
    # every step of every rollout is in D (IWR has no filter)
    assert len(ds) == sum(h["num_steps"] for h in res.history)
    assert all(h["expert_id"] == 0 for h in res.history)
