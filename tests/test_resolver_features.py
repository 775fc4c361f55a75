"""``resolver_features="novice"``: the resolver's similarity compares the novice's last hidden
layer (``MLPPolicy.features``) instead of the observations (merge.py, loop.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from megadagger.il import METHODS, MethodConfigError, run_training
from megadagger.il.loop import resolver_embedding
from megadagger.il.policy import MLPPolicy

from .rules_tasks import ScriptedTask


def _set_weights(p: MLPPolicy) -> None:
    with torch.no_grad():
        p.layers[0].weight.copy_(torch.tensor([[1.0, 0.0], [0.0, -1.0]]))
        p.layers[0].bias.copy_(torch.tensor([0.0, 0.5]))
        p.layers[1].weight.copy_(torch.tensor([[2.0, 3.0]]))
        p.layers[1].bias.copy_(torch.tensor([0.25]))


def test_features_are_the_last_hidden_layer_after_its_relu():
    p = MLPPolicy(obs_dim=2, act_dim=1, hidden=(2,))
    _set_weights(p)
    # x = (2, 1): pre-activation (2, -1 + 0.5) = (2, -0.5); after the ReLU (2, 0)
    # x = (-1, -3): (-1, 3.5) -> (0, 3.5)
    obs = np.array([[2.0, 1.0], [-1.0, -3.0]], np.float32)
    assert p.features(obs).tolist() == [[2.0, 0.0], [0.0, 3.5]]
    # the output layer reads exactly these: 2*2 + 0.25 and 3*3.5 + 0.25
    assert p.predict(obs)[:, 0].tolist() == [4.25, 10.75]
    # chunking does not change the result
    assert p.features(obs, batch_rows=1).tolist() == [[2.0, 0.0], [0.0, 3.5]]


def test_features_see_the_normalised_input():
    p = MLPPolicy(obs_dim=2, act_dim=1, hidden=(2,), normalization="scale", scale=0.5)
    _set_weights(p)
    # (4, 2) * 0.5 = (2, 1): the case above
    assert p.features(np.array([[4.0, 2.0]], np.float32)).tolist() == [[2.0, 0.0]]


def _cfg(**kw):
    return METHODS["mega-dagger"].with_(updates_per_round=1, hidden=(8,), control="expert",
                                        experts="round_robin", epsilon=0.95, **kw)


def test_the_resolver_groups_by_the_novices_features(monkeypatch):
    # One-hot states e_t (ScriptedTask): different steps are orthogonal in observation space.
    # Labels 10 (e + 1) + t, sigma 1, 3, 2 for experts 0, 1, 2, progress t.
    # - observations: each step groups only with the same step of other rollouts; its winner is
    #   expert 1 (highest sigma), so after three rollouts the labels are 20 + t;
    # - novice features that map every state to one vector: all samples form one group whose
    #   winner is expert 1's step 2 (highest sigma and progress), label 22 everywhere.
    calls: list[tuple[int, int]] = []

    def same_vector(self, obs, batch_rows=65536):
        calls.append(np.shape(obs))
        return np.ones((len(obs), 4), np.float32)

    monkeypatch.setattr(MLPPolicy, "features", same_vector)
    task = ScriptedTask(3, num_experts=3, label=lambda e, t: 10.0 * (e + 1) + t,
                        sigma=lambda e, t: (1.0, 3.0, 2.0)[e], progress=lambda e, t: float(t))
    by_obs = run_training(task, _cfg(), 3, seed=0).dataset.column("action")[:, 0]
    assert calls == []  # the default never asks for features
    assert by_obs.tolist() == [20.0, 21.0, 22.0] * 3
    by_features = run_training(task, _cfg(resolver_features="novice"), 3, seed=0)
    assert by_features.dataset.column("action")[:, 0].tolist() == [22.0] * 9
    # rollouts 1 and 2 each embed the new rollout's 3 kept samples and the stored ones (3, then 6)
    assert calls == [(3, 4), (3, 4), (3, 4), (6, 4)]


def test_bad_settings_are_named():
    with pytest.raises(MethodConfigError, match="resolver_features"):
        _cfg(resolver_features="scan")
    with pytest.raises(MethodConfigError, match="resolver_rule"):
        _cfg(resolver_rule="authors", resolver_features="novice")
    with pytest.raises(MethodConfigError, match="resolver_features"):
        resolver_embedding(_cfg(resolver_features="novice"), object())
    assert resolver_embedding(_cfg(resolver_features="novice", use_resolver=False), object()) is None
    assert resolver_embedding(_cfg(), object()) is None


def test_the_option_is_left_out_of_unit_ids_at_its_default():
    from megadagger.experiments.protocol import TrainingSpec
    from megadagger.experiments.runner import _LATE_DEFAULTS

    assert (_LATE_DEFAULTS["training"]["resolver_features"] == TrainingSpec().resolver_features
            == "observation")
