"""Merging one collected rollout into the aggregate dataset D (Algorithm 1, lines 9–11).

:func:`merge_rollout` applies, in order: the random-truncation control (the paper's Fig. 5, in
place of the data filter), conflict resolution of the rollout's kept samples against D's
training view (MEGA-DAgger; :func:`~megadagger.il.conflict.resolve_conflicts`), and the append.
Every sample is appended, with its status: the dataset is the raw log too, and only ``KEPT``
samples are trained on. Relabelled samples record the row whose label won and the rollout at
which it happened (:meth:`~megadagger.il.dataset.Dataset.set_labels`). With
``MethodConfig.resolver_safety_horizon`` > 0 the resolver scores each sample by
:func:`safety_ahead` instead of its own sigma. With ``MethodConfig.resolver_rule = "authors"`` the
authors' released rule (:mod:`megadagger.il.conflict_authors`) runs instead: every expert-labelled
sample of the rollout, before any cut, against D's training view, one at a time. With
``MethodConfig.resolver_features = "novice"`` the similarity compares the novice's features of
the samples (``embed``) instead of their observations.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable
from typing import Any

import numpy as np

from .collect import RolloutData
from .conflict import resolve_conflicts
from .conflict_authors import newest_beats_all
from .data_filter import random_truncation
from .dataset import Dataset, Status
from .methods import MethodConfig

__all__ = ["merge_rollout", "safety_ahead", "stored_safety_ahead"]


def safety_ahead(rollout_id: np.ndarray, step: np.ndarray, safety: np.ndarray,
                 horizon: int) -> np.ndarray:
    """The smallest safety score sigma in the next ``horizon`` steps of each sample's rollout.

    Args:
        rollout_id, step: ``(n,)`` integers: each sample's rollout and its step in that episode.
        safety: ``(n,)`` sigma of each sample (the task's units; NaN: unknown).
        horizon: steps to look ahead (>= 0; 0 returns sigma itself).

    Returns:
        ``(n,)`` float32: for sample i, the minimum of sigma over the samples j of the same
        rollout with ``step_i <= step_j <= step_i + horizon`` (i included). A NaN sigma is
        ignored unless every one in the window is NaN. The rows may come in any order.
    """
    rid = np.asarray(rollout_id, dtype=np.int64)
    st = np.asarray(step, dtype=np.int64)
    sig = np.asarray(safety, dtype=np.float32)
    n = sig.size
    ordered = n < 2 or bool(np.all((rid[1:] > rid[:-1]) | ((rid[1:] == rid[:-1]) & (st[1:] > st[:-1]))))
    order = None if ordered else np.lexsort((st, rid))
    if order is not None:
        rid, st, sig = rid[order], st[order], sig[order]
    out = sig.copy()
    # rows are sorted by (rollout, step), so a row k places ahead is at least k steps ahead
    for k in range(1, min(int(horizon), n - 1) + 1):
        near = (rid[k:] == rid[:-k]) & (st[k:] - st[:-k] <= horizon)
        if not near.any():
            break  # offset k + 1 is further ahead still, for every row
        out[:-k] = np.fmin(out[:-k], np.where(near, sig[k:], np.nan))
    if order is not None:
        unsorted = np.empty_like(out)
        unsorted[order] = out
        out = unsorted
    return out


# per dataset: (horizon, rows covered, safety_ahead of those rows, their largest rollout id). A
# row's value depends only on its own rollout, and rollouts are appended whole, so a merge only
# computes the rows appended since (the dataset's raw log is never rewritten; a reloaded dataset
# is a new object and starts again)
_AHEAD_CACHE: weakref.WeakKeyDictionary[Dataset, tuple[int, int, np.ndarray, int]] = \
    weakref.WeakKeyDictionary()


def stored_safety_ahead(ds: Dataset, horizon: int) -> np.ndarray:
    """:func:`safety_ahead` of every row of ``ds`` (``(len(ds),)`` float32), computing only the
    rows appended since the last call for this dataset and horizon when they are whole new
    rollouts (rollout ids above every earlier one); otherwise all rows again."""
    n = len(ds)
    rid, step, sig = ds.column("rollout_id"), ds.column("step"), ds.column("safety")
    hit = _AHEAD_CACHE.get(ds)
    start, prev, top = 0, None, -1
    if hit is not None and hit[0] == horizon and 0 < hit[1] <= n:
        if hit[1] == n:
            return hit[2]
        if int(rid[hit[1]:].min()) > hit[3]:
            start, prev, top = hit[1], hit[2], hit[3]
    vals = safety_ahead(rid[start:], step[start:], sig[start:], horizon)
    out = vals if prev is None else np.concatenate([prev, vals])
    _AHEAD_CACHE[ds] = (horizon, n, out, max(top, int(rid[start:].max())) if n else -1)
    return out


def _similarity_args(ds: Dataset, rows_old: np.ndarray, cfg: MethodConfig) -> dict[str, Any]:
    """The resolver's similarity and winner settings: none for the paper's cosine and omega
    winner (its call is unchanged); for ``"action-radius"`` the calibration inputs (the stored
    rows' experts, their labels as recorded, the gate thresholds as the action tolerance); for
    the ``"consensus"`` winner the rule and, when set, the gate thresholds as its label scale;
    for ``resolver_overwrite="conflicting"`` the rule and the gate thresholds as the tolerance."""
    out: dict[str, Any] = {}
    tol = None if cfg.gate_thresholds is None else np.asarray(cfg.gate_thresholds, dtype=np.float64)
    needs_tol = ("resolver_overwrite = 'conflicting'" if cfg.resolver_overwrite == "conflicting"
                 else "similarity = 'action-radius'" if cfg.similarity == "action-radius" else "")
    if needs_tol and tol is None:
        raise ValueError(f"MethodConfig.{needs_tol} needs gate_thresholds (the action "
                         "tolerance); prepare the method for its task")
    if cfg.resolver_winner != "omega":  # the paper's call stays unchanged
        out["winner"] = cfg.resolver_winner
    if cfg.resolver_overwrite != "all":
        out["overwrite"] = cfg.resolver_overwrite
    if out and tol is not None:  # the consensus scale and the conflict test
        out["action_tolerance"] = tol
    if cfg.similarity == "cosine":
        return out
    out["similarity"] = cfg.similarity
    if cfg.similarity == "action-radius":
        out.update(old_source=ds.column("expert_id")[rows_old],
                   old_original_actions=ds.column("original_action")[rows_old],
                   action_tolerance=tol, radius_mismatch=cfg.radius_mismatch)
    return out


def _authors_rule(ds: Dataset, ro: RolloutData, cfg: MethodConfig, r: int,
                  rows_old: np.ndarray) -> dict[str, Any]:
    """The authors' rule (:func:`~megadagger.il.conflict_authors.newest_beats_all`) for rollout
    ``r`` before it is appended: its expert-labelled samples, cut or not, against the stored
    training rows, whose current progress and sigma are those of the sample they last took their
    label from (``replaced_by``). Relabels the stored rows in place; returns the summary."""
    labelled = np.flatnonzero(ro.status != Status.NOT_LABELLED)
    by = ds.column("replaced_by")[rows_old]
    src = np.where(by >= 0, by, rows_old)
    res = newest_beats_all(
        ro.obs[labelled], ro.safety[labelled], ro.progress[labelled], ro.action[labelled],
        ds.column("obs")[rows_old], ds.column("safety")[src], ds.column("progress")[src],
        ds.column("action")[rows_old], epsilon=cfg.epsilon, weights=cfg.omega_weights)
    changed = np.flatnonzero(res.winner >= 0)
    ds.set_labels(rows_old[changed], res.actions[changed],
                  replaced_by=len(ds) + labelled[res.winner[changed]], at_rollout=r)
    return res.summary()


def merge_rollout(ds: Dataset, ro: RolloutData, cfg: MethodConfig, r: int,
                  rng: np.random.Generator,
                  embed: Callable[[np.ndarray], np.ndarray] | None = None) -> dict[str, Any]:
    """Append rollout ``r`` (``ro``) to ``ds`` as method ``cfg`` does; return the resolver's
    summary (empty when no conflict resolution ran). ``rng`` draws the random truncation.
    ``embed`` maps ``(n, obs_dim)`` observations to ``(n, k)`` features; it is required by, and
    only used with, ``cfg.resolver_features = "novice"`` (the novice's
    :meth:`~megadagger.il.policy.MLPPolicy.features`), whose similarity compares features."""
    novice_features = cfg.use_resolver and cfg.resolver_features == "novice"
    if novice_features and embed is None:
        raise ValueError("MethodConfig.resolver_features = 'novice' needs the novice's feature "
                         "map (merge_rollout(..., embed=policy.features))")
    status = ro.status.copy()
    if cfg.random_truncation and len(ro):
        status = random_truncation(len(ro), ro.meta["filter_would_keep"], rng)
    keep = status == Status.KEPT
    new_actions = ro.action.copy()
    info: dict[str, Any] = {}
    rows_old = ds.training_rows()
    base = len(ds)
    new_rows = base + np.arange(len(ro))
    if cfg.use_resolver and cfg.resolver_rule == "authors":
        if rows_old.size and len(ro):
            info = _authors_rule(ds, ro, cfg, r, rows_old)
        replaced_new = None
    elif cfg.use_resolver and keep.any() and rows_old.size:
        new_safety, old_safety = ro.safety, ds.column("safety")[rows_old]
        if cfg.resolver_safety_horizon:  # score each label by where following it led
            h = cfg.resolver_safety_horizon
            new_safety = safety_ahead(np.zeros(len(ro), np.int64), ro.step, ro.safety, h)
            old_safety = stored_safety_ahead(ds, h)[rows_old]
        new_obs, old_obs = ro.obs[keep], ds.column("obs")[rows_old]
        if novice_features:
            new_obs, old_obs = embed(new_obs), embed(old_obs)
        res = resolve_conflicts(
            new_obs, new_safety[keep], ro.progress[keep], ro.action[keep],
            old_obs, old_safety,
            ds.column("progress")[rows_old], ds.column("action")[rows_old],
            epsilon=cfg.epsilon, weights=cfg.omega_weights, **_similarity_args(ds, rows_old, cfg))
        rep = res.report
        kept_rows = new_rows[keep]

        def to_row(idx: np.ndarray, is_new: np.ndarray) -> np.ndarray:
            return np.where(is_new, kept_rows[np.where(is_new, idx, 0)],
                            rows_old[np.where(is_new, 0, idx)])

        info = rep.summary()
        if cfg.relabel_stored:
            ds.set_labels(rows_old[rep.old_replaced], res.old_actions[rep.old_replaced],
                          replaced_by=to_row(rep.old_winner_index, rep.old_winner_is_new),
                          at_rollout=r)
        else:  # stored labels are final: the group's winner only relabels the new samples
            info["old_replaced"] = 0
            info["old_replaced_skipped"] = int(rep.old_replaced.size)
        new_actions[np.flatnonzero(keep)] = res.new_actions
        replaced_new = (kept_rows[rep.new_replaced],
                        to_row(rep.new_winner_index, rep.new_winner_is_new))
    else:
        replaced_new = None
    ds.append(ro.obs, ro.action, expert_id=ro.meta["expert_id"], rollout_id=r,
              step=ro.step, safety=ro.safety, progress=ro.progress, status=status,
              extras=ro.extras, expert_in_control=ro.expert_in_control,
              novice_action=ro.novice_action)
    if replaced_new is not None and replaced_new[0].size:
        ds.set_labels(replaced_new[0], new_actions[replaced_new[0] - base],
                      replaced_by=replaced_new[1], at_rollout=r)
    return info
