"""Expertise estimated per demonstrator, in the style of ILEED (Beliaev et al. 2022).

ILEED learns each demonstrator's expertise jointly with the policy and lets reliable
demonstrators' labels count for more. This module is a simpler, EM-style stand-in for that idea
(not the paper's model): each expert ``k`` labels with the novice's action plus zero-mean
Gaussian noise of its own variance ``sigma_k**2``, the same for every state. Given the novice,
the maximum-likelihood ``sigma_k**2`` is the mean squared residual of ``k``'s labels
(:func:`expert_residuals`); given the variances, the maximum-likelihood novice minimises the
squared error weighted by ``1 / sigma_k**2``. The loop alternates the two: after each update the
variances are re-estimated from the new novice, and the next update draws its minibatch rows in
proportion to the weights (:func:`reliability_weights`).

The reliability ``r_k = sigma_min**2 / sigma_k**2`` is that inverse-variance weight scaled so
the most reliable expert has 1; it is clipped below at a floor, so no expert's labels are ever
wholly dropped (a soft counterpart of conflict resolution's hard choice). It is scale-free in
the actions: multiplying every label and prediction by a constant leaves it unchanged.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["VARIANCE_FLOOR", "expert_reliability", "expert_residuals", "reliability_weights"]

#: the smallest residual variance (squared action units) a reliability is computed with, so an
#: expert the novice fits exactly does not divide by zero
VARIANCE_FLOOR = 1e-8


def expert_residuals(predicted: np.ndarray, labels: np.ndarray, expert_id: np.ndarray,
                     num_experts: int) -> tuple[np.ndarray, np.ndarray]:
    """Each expert's mean squared residual and sample count.

    Args:
        predicted: ``(N, act_dim)`` the novice's actions on the samples' observations.
        labels: ``(N, act_dim)`` the samples' labels.
        expert_id: ``(N,)`` which expert labelled each sample, integers in ``[0, num_experts)``.
        num_experts: ``K``.

    Returns:
        ``(K,)`` float64 mean over expert ``k``'s samples of the squared residual averaged over
        the action dimensions (the trainer's MSE), NaN for an expert without samples; and
        ``(K,)`` int64 sample counts.
    """
    p = np.asarray(predicted, np.float64)
    y = np.asarray(labels, np.float64)
    e = np.asarray(expert_id).reshape(-1).astype(np.int64)
    if p.shape != y.shape or p.ndim != 2 or p.shape[0] != e.size:
        raise ValueError(f"expert_residuals: predicted {p.shape}, labels {y.shape} and "
                         f"expert_id {e.shape} do not match")
    if e.size and (e.min() < 0 or e.max() >= num_experts):
        raise ValueError(f"expert_residuals: expert ids must be in [0, {num_experts}), "
                         f"got {int(e.min())}..{int(e.max())}")
    sq = ((p - y) ** 2).mean(axis=1) if p.shape[1] else np.zeros(e.size)
    counts = np.bincount(e, minlength=num_experts)
    sums = np.bincount(e, weights=sq, minlength=num_experts)
    with np.errstate(invalid="ignore", divide="ignore"):
        mse = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    return mse, counts


def expert_reliability(mse: np.ndarray, floor: float) -> np.ndarray:
    """Reliabilities ``(K,)`` in ``[floor, 1]`` from residual variances ``mse`` ``(K,)``.

    ``r_k = max(floor, s_min / s_k)`` with ``s_k = max(mse_k, VARIANCE_FLOOR)`` and ``s_min``
    the smallest ``s_k``; an expert with no samples (NaN) gets 1, as does every expert when
    none has samples.
    """
    m = np.asarray(mse, np.float64).reshape(-1)
    have = np.isfinite(m)
    r = np.ones(m.size, np.float64)
    if have.any():
        s = np.maximum(m[have], VARIANCE_FLOOR)
        r[have] = np.maximum(float(floor), s.min() / s)
    return r


def reliability_weights(expert_id: np.ndarray, reliability: Any) -> np.ndarray:
    """The minibatch weights ``(N,)`` float64 summing to 1: ``r[expert_id[i]]`` normalised.

    ``reliability``: ``(K,)`` positive, one per expert; a sample of an expert beyond ``K``
    (not yet estimated) counts 1.
    """
    e = np.asarray(expert_id).reshape(-1).astype(np.int64)
    if e.size == 0:
        return np.zeros(0, np.float64)
    r = np.asarray(reliability, np.float64).reshape(-1)
    k = max(int(e.max()) + 1, r.size)
    table = np.ones(k, np.float64)
    table[: r.size] = r
    w = table[e]
    return w / w.sum()
