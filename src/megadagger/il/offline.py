"""Offline training from recorded drivers: replay a recording's rollouts through the method loop.

A recording (people driving in the simulator with ``megadagger drive``, bags imported with
``import-bag``, or the raw log of an earlier run) is a :class:`Dataset` whose rollout records
give the order in which the rollouts were recorded. :class:`ReplayedRollouts` is a rollout source
of :func:`megadagger.il.run_training` (the one training loop; :func:`run_offline_training` is
that call): every recorded rollout is treated as if it had just been collected by
:func:`megadagger.il.collect_rollout`, then the loop's steps follow: conflict resolution against
everything merged so far, append, train every ``period`` rollouts (the online rule), checkpoints.
This module holds only what is specific to a replay:

* the labelled samples of a rollout are its rows driven by the expert/person
  (``expert_in_control``) that are not ``NOT_LABELLED``, with their label **as recorded**
  (``original_action``): an earlier filter or relabelling is undone and done again by the method;
* nothing was terminated while recording, so the filter (:func:`offline_filter`) drops *every*
  unsafe labelled sample and the ``beta`` labelled samples before each one, not only the first
  (the person recovered and drove on; the samples after a recovery are kept);
* the novice is not asked anything: it is trained on the recording, it drives nothing, so the
  methods differ only in filter and resolver (``bc`` = neither, ``hg-dagger-filter`` = filter,
  ``mega-dagger`` = both).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .collect import RolloutData
from .data_filter import SafetyFilter
from .dataset import Dataset, Status
from .loop import RolloutSource, TrainingResult, run_training, training_period
from .methods import MethodConfig, safety_filter
from .policy import MLPPolicy

__all__ = ["ReplayedRollouts", "offline_filter", "recorded_rollouts", "run_offline_training"]


def recorded_rollouts(ds: Dataset) -> list[RolloutData]:
    """The labelled samples of every rollout of ``ds``, in recording order.

    Order: the order of ``ds.rollouts`` (the rollout records), then any rollout id present only
    in the rows, ascending. Samples keep their step order. Each :class:`RolloutData` has
    ``meta`` = the rollout record (``expert_id`` from the rows if the record lacks it), status
    all ``KEPT`` (the filter is applied afterwards) and the recording's extras.
    """
    rid = ds.column("rollout_id")
    labelled = ds.column("expert_in_control") & (ds.column("status") != Status.NOT_LABELLED)
    order: list[int] = []
    records: dict[int, dict[str, Any]] = {}
    for rec in ds.rollouts:
        if "rollout_id" in rec and int(rec["rollout_id"]) not in records:
            records[int(rec["rollout_id"])] = rec
            order.append(int(rec["rollout_id"]))
    order += sorted(set(np.unique(rid).tolist()) - set(order))
    out = []
    for r in order:
        rows = np.flatnonzero((rid == r) & labelled)
        rows = rows[np.argsort(ds.column("step")[rows], kind="stable")]
        meta = dict(records.get(r, {"rollout_id": r}))
        if "expert_id" not in meta:
            eids = ds.column("expert_id")[np.flatnonzero(rid == r)]
            meta["expert_id"] = int(eids[0]) if eids.size else 0
        k = rows.size
        out.append(RolloutData(
            obs=ds.column("obs")[rows].copy(), action=ds.column("original_action")[rows].copy(),
            safety=ds.column("safety")[rows].copy(), progress=ds.column("progress")[rows].copy(),
            step=ds.column("step")[rows].copy(),
            expert_in_control=np.ones(k, bool), status=np.full(k, Status.KEPT, np.int8),
            novice_action=ds.column("novice_action")[rows].copy(), meta=meta,
            extras={name: ds.column(name)[rows].copy() for name in ds.extras}))
    return out


def offline_filter(safety: np.ndarray, flt: SafetyFilter, outcome: str | None = None
                   ) -> np.ndarray:
    """Statuses ``(k,)`` of ``k`` labelled samples of a recording after the data filter.

    Every sample with ``flt.is_unsafe(sigma)`` is ``FILTERED_UNSAFE`` and the ``flt.beta``
    samples before each one (not already unsafe) ``FILTERED_BETA``; if ``outcome`` is in
    ``flt.truncate_on_outcomes`` the last ``beta`` samples are ``FILTERED_OUTCOME``.
    Example: sigma ``[1, 1, 1, -1, 1, 1, -1]``, beta 1 -> ``[K, K, B, U, K, B, U]``.
    """
    sig = np.asarray(safety, np.float64)
    k = sig.size
    out = np.full(k, Status.KEPT, np.int8)
    unsafe = sig < flt.threshold  # NaN is never unsafe
    for u in np.flatnonzero(unsafe):
        lo = max(0, u - flt.beta)
        seg = out[lo:u]
        seg[seg == Status.KEPT] = Status.FILTERED_BETA
    out[unsafe] = Status.FILTERED_UNSAFE
    if outcome is not None and outcome in flt.truncate_on_outcomes and k:
        tail = out[max(0, k - flt.beta):]
        tail[tail == Status.KEPT] = Status.FILTERED_OUTCOME
    return out



def replay_refusal(cfg: MethodConfig) -> str | None:
    """Why a recording cannot stand for the data of method ``cfg`` (``None``: it can). The one
    rule for offline training: :class:`ReplayedRollouts` refuses these methods, and
    ``megadagger train --dataset`` offers only the others."""
    if cfg.record_novice_steps or cfg.sample_weights == "intervention":
        return (f"method {cfg.name!r} learns from the novice's own steps and weights them against "
                "interventions; an offline replay keeps only the expert's steps (record_novice_steps "
                "and intervention weights have no offline meaning)")
    if cfg.control == "novelty":
        return (f"method {cfg.name!r} is robot-gated: the novice asks for help while it drives, "
                "which a recording cannot replay")
    if cfg.oracle_drop_flagged:
        return ("MethodConfig.oracle_drop_flagged asks the live task which episodes had bad labels; "
                "a recording cannot tell")
    return None

class ReplayedRollouts(RolloutSource):
    """The rollouts of a recording as a rollout source of :func:`megadagger.il.run_training`:
    rollout ``r`` is the ``r``-th recorded rollout (:func:`recorded_rollouts`), its labelled
    samples filtered by :func:`offline_filter` (with ``use_filter``; with the random-truncation
    control, the count the filter would keep is noted for it).

    Args:
        recording: the recorded dataset (see module doc for which rows are used).
        period: train after every ``period`` rollouts (and after the last); default: the online
            run's rule (:func:`megadagger.il.loop.training_period`) with the number of distinct
            experts recorded: 1 with ``train_every == "rollout"`` or ``experts == "single"``,
            else one iteration of M rollouts.
        policy_kwargs: extra :class:`MLPPolicy` arguments (e.g. ``obs_spec``).
    """

    def __init__(self, recording: Dataset, *, period: int | None = None,
                 policy_kwargs: dict[str, Any] | None = None) -> None:
        self.recording = recording
        self.rollouts = recorded_rollouts(recording)
        self.obs_dim, self.act_dim = recording.obs_dim, recording.act_dim
        self.num_rollouts = len(self.rollouts)
        self.num_experts = max(1, len({int(ro.meta.get("expert_id", 0)) for ro in self.rollouts}))
        self._period = period
        self.policy_kwargs = policy_kwargs

    def start_kwargs(self) -> dict[str, Any]:
        return {"policy_kwargs": self.policy_kwargs, "train_config": {"offline": True},
                "extras": self.recording.extras}

    def period(self, cfg: MethodConfig) -> int:
        return self._period if self._period is not None else training_period(cfg, self.num_experts)

    def check(self, cfg: MethodConfig) -> None:
        reason = replay_refusal(cfg)
        if reason is not None:
            raise ValueError(reason)

    def begin(self, cfg: MethodConfig, policy: Any, history: list[dict[str, Any]]) -> None:
        self.flt = safety_filter(cfg)

    def rollout(self, r: int, cfg: MethodConfig, policy: MLPPolicy, seed: int,
                rng: np.random.Generator) -> RolloutData:
        ro = self.rollouts[r]
        if cfg.use_filter:
            ro.status = offline_filter(ro.safety, self.flt, ro.meta.get("outcome"))
        if cfg.random_truncation:  # the control keeps as many samples as the filter would
            ro.meta["filter_would_keep"] = int(
                (offline_filter(ro.safety, self.flt, ro.meta.get("outcome")) == Status.KEPT).sum())
        ro.meta["num_recorded"] = len(ro)
        ro.meta["num_not_labelled"] = 0  # a replay holds the labelled samples only
        ro.meta["num_kept"] = int((ro.status == Status.KEPT).sum())
        return ro

    def record(self, r: int, ro: RolloutData) -> dict[str, Any]:
        return {**ro.meta, "rollout_id": r, "recorded_rollout_id": ro.meta.get("rollout_id", r)}


def run_offline_training(recording: Dataset, cfg: MethodConfig | str, seed: int = 0, *,
                         checkpoint_dir: str | Path | None = None, checkpoint_every: int = 100,
                         resume: bool = True, period: int | None = None, policy_kwargs:
                         dict[str, Any] | None = None,
                         callback: Callable[[int, MLPPolicy, dict[str, Any]], None] | None = None,
                         run_info: dict[str, Any] | None = None) -> TrainingResult:
    """Train a novice on the rollouts of ``recording`` replayed in recording order:
    :func:`megadagger.il.run_training` with the source :class:`ReplayedRollouts`.

    Args:
        recording, period, policy_kwargs: as :class:`ReplayedRollouts`.
        cfg: method (``use_filter``, ``use_resolver``, the training cadence and
            ``skip_update_if_nothing_kept`` matter; the control rule does not).
        seed: policy initialisation and minibatches.
        checkpoint_dir, checkpoint_every, resume, callback, run_info: as
            :func:`megadagger.il.run_training`.

    Returns:
        the trained policy, the merged dataset (statuses and relabels of this method; the
        recording's extras), the per-rollout history (same records as an online run's log) and
        the rollout count.
    """
    return run_training(ReplayedRollouts(recording, period=period, policy_kwargs=policy_kwargs),
                        cfg, None, seed, checkpoint_dir=checkpoint_dir,
                        checkpoint_every=checkpoint_every, resume=resume, callback=callback,
                        run_info=run_info)
