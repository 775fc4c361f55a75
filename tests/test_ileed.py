"""Expertise estimated per demonstrator (ILEED-style): reliabilities from the novice's residuals.

Hand-made cases: residuals with known per-expert variances, the weights of a known mix, a
regression with one noisy expert whose reliability must fall, and short runs of the method on a
task where one of three experts often gives the reversed label.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from megadagger.il import (
    METHODS,
    Dataset,
    MethodConfigError,
    MLPPolicy,
    StepResult,
    Trainer,
    run_training,
)
from megadagger.il.expertise import expert_reliability, expert_residuals, reliability_weights
from megadagger.il.loop import novice_reliability, training_weights

W = np.array([[1.0, -0.5], [0.5, 1.0]], np.float32)  # the clean experts' map: action = W @ obs


def test_residuals_and_reliabilities_of_known_variances() -> None:
    # predictions 0; expert 0 labels +-0.5 (mse 0.25), expert 1 +-1 (1.0), expert 2 +-2 (4.0)
    ids = np.array([0, 0, 1, 1, 2, 2])
    labels = np.array([[0.5, -0.5], [-0.5, 0.5], [1, 1], [-1, -1], [2, -2], [-2, 2]], np.float64)
    mse, n = expert_residuals(np.zeros((6, 2)), labels, ids, 4)
    np.testing.assert_allclose(mse[:3], [0.25, 1.0, 4.0])
    assert np.isnan(mse[3]) and n.tolist() == [2, 2, 2, 0]
    np.testing.assert_allclose(expert_reliability(mse, 0.01), [1.0, 0.25, 0.0625, 1.0])
    np.testing.assert_allclose(expert_reliability(mse, 0.1), [1.0, 0.25, 0.1, 1.0])  # the floor
    # scale-free: labels in other units give the same reliabilities
    mse10, _ = expert_residuals(np.zeros((6, 2)), 10 * labels, ids, 3)
    np.testing.assert_allclose(expert_reliability(mse10, 0.01), [1.0, 0.25, 0.0625])
    np.testing.assert_allclose(expert_reliability(np.full(2, np.nan), 0.01), [1.0, 1.0])
    np.testing.assert_allclose(expert_reliability(np.zeros(2), 0.01), [1.0, 1.0])  # exact fits
    with pytest.raises(ValueError, match="expert ids"):
        expert_residuals(np.zeros((1, 2)), np.zeros((1, 2)), np.array([3]), 3)


def test_weights_are_the_experts_reliabilities_normalised() -> None:
    w = reliability_weights(np.array([0, 0, 1, 2, 3]), [1.0, 0.5, 0.25])  # expert 3 unknown: 1
    np.testing.assert_allclose(w, np.array([1.0, 1.0, 0.5, 0.25, 1.0]) / 3.75)
    np.testing.assert_allclose(reliability_weights(np.array([2, 1]), []), [0.5, 0.5])
    assert reliability_weights(np.zeros(0, int), [1.0]).shape == (0,)


def _dataset(noisy: bool, seed: int = 0) -> Dataset:
    """Three experts label 40 states each with W @ obs; expert 2's labels get N(0, 0.6^2) noise."""
    rng = np.random.default_rng(seed)
    ds = Dataset(2, 2)
    for k in range(3):
        obs = rng.uniform(-1, 1, (40, 2)).astype(np.float32)
        act = obs @ W.T
        if noisy and k == 2:
            act = act + rng.normal(0, 0.6, act.shape).astype(np.float32)
        ds.append(obs, act, expert_id=k, rollout_id=k, step=np.arange(40), safety=1.0, progress=1.0)
    return ds


def _novice(ds: Dataset, weights: np.ndarray | None = None) -> MLPPolicy:
    torch.manual_seed(0)
    p = MLPPolicy(2, 2, (32,))
    obs, act = ds.training_view()
    Trainer(p, lr=3e-3, seed=0).update(obs, act, 600, weights=weights)
    return p


def test_a_noisy_experts_reliability_falls_and_its_samples_weigh_least() -> None:
    clean, noisy = _dataset(False), _dataset(True)
    r_clean = novice_reliability(_novice(clean), clean, 0.01, 3)
    r = novice_reliability(_novice(noisy), noisy, 0.01, 3)
    assert r.shape == (3,) and r.max() == 1.0
    assert int(np.argmin(r)) == 2 and r[2] < 0.5 * min(r[0], r[1])
    assert r[2] < 0.5 * r_clean[2]  # the same expert, noisy: its reliability falls
    cfg = METHODS["ileed"]
    w = training_weights(cfg, noisy, r)
    ids = noisy.column("expert_id")[noisy.training_rows()]
    assert w.sum() == pytest.approx(1.0)
    assert w[ids == 2].max() < w[ids != 2].min()
    np.testing.assert_allclose(w[ids == 2] / w[ids == 0].max(), r[2] / r[0])
    assert training_weights(METHODS["mega-dagger"], noisy, r) is None


class MapTask:
    """obs in [-1, 1]^2 drawn per step from the episode seed; clean experts label W @ obs, expert
    2 gives the reversed label -W @ obs on 60% of its steps; 20 steps an episode."""

    obs_dim, act_dim, num_experts = 2, 2, 3
    gate_thresholds = (0.0, 0.0)  # the expert takes over on every step: all steps labelled

    def reset(self, seed: int, expert: int) -> np.ndarray:
        self.rng, self.expert, self.t = np.random.default_rng(seed), expert, 0
        self.obs = self.rng.uniform(-1, 1, 2).astype(np.float32)
        self.flip = self.rng.random() < 0.6
        return self.obs.copy()

    def expert_action(self) -> np.ndarray:
        a = W @ self.obs
        return (-a if self.expert == 2 and self.flip else a).astype(np.float32)

    def step(self, action: np.ndarray, expert_in_control: bool) -> StepResult:
        self.t += 1
        self.obs = self.rng.uniform(-1, 1, 2).astype(np.float32)
        self.flip = self.rng.random() < 0.6
        done = self.t >= 20
        return StepResult(self.obs.copy(), done=done, outcome="end" if done else None, safety=1.0,
                          progress=1.0)


def _run(name: str, **kw):
    cfg = METHODS[name].with_(updates_per_round=150, hidden=(32,), lr=3e-3, **kw)
    return run_training(MapTask(), cfg, 9, seed=2)


def test_the_run_learns_the_reliabilities_and_fits_the_clean_experts() -> None:
    res = _run("ileed")
    h = res.history
    # after rollout 0 only expert 0 has labels (the reference, 1); the others are unknown (1)
    assert h[0]["reliability"] == [1.0, 1.0, 1.0]
    assert h[2]["reliability"][2] < 1.0  # estimated after the update that first saw expert 2
    r = np.array(h[-1]["reliability"])
    assert int(np.argmin(r)) == 2 and r[2] < 0.2 and min(r[0], r[1]) > 0.5
    # recorded after the update, with the final novice
    np.testing.assert_array_equal(r, novice_reliability(res.policy, res.dataset, 0.01, 3))
    # the same run drawing uniformly fits the reversed labels in too (a shrunk map)
    uni = _run("ileed", sample_weights="uniform")
    assert "reliability" not in uni.history[-1]
    x = np.random.default_rng(9).uniform(-1, 1, (200, 2)).astype(np.float32)
    err = float(np.mean((res.policy.predict(x) - x @ W.T) ** 2))
    err_uniform = float(np.mean((uni.policy.predict(x) - x @ W.T) ** 2))
    assert err < 0.5 * err_uniform


def test_the_methods() -> None:
    for name, flt in (("ileed", False), ("ileed-filter", True)):
        m = METHODS[name]
        assert m.sample_weights == "reliability" and m.use_filter is flt
        assert m.control == "gate" and m.experts == "round_robin" and not m.use_resolver
    with pytest.raises(MethodConfigError, match="reliability_floor"):
        METHODS["ileed"].with_(reliability_floor=0.0)
    with pytest.raises(MethodConfigError, match="reliability_floor"):
        METHODS["ileed"].with_(reliability_floor=1.5)


def test_offline_replay_estimates_the_reliabilities_too() -> None:
    # the live run's raw log replayed: only the experts' labels are needed
    from megadagger.il.offline import run_offline_training

    rec = _run("ileed").dataset
    cfg = METHODS["ileed"].with_(updates_per_round=150, hidden=(32,), lr=3e-3)
    r = np.array(run_offline_training(rec, cfg, seed=2).history[-1]["reliability"])
    assert r.shape == (3,) and int(np.argmin(r)) == 2 and r[2] < 0.2
    with pytest.raises(ValueError, match="offline"):
        run_offline_training(rec, "iwr")
