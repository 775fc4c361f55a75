"""Offline training from recorded drivers: replay a recording's rollouts through the method loop.

A recording (people driving in the simulator with ``megadagger drive``, bags imported with
``import-bag``, or the raw log of an earlier run) is a :class:`Dataset` whose rollout records
give the order in which the rollouts were recorded. :func:`run_offline_training` treats every
recorded rollout as if it had just been collected by :func:`megadagger.il.collect_rollout` and
runs the same per-rollout steps as :func:`megadagger.il.run_training`: data filter, conflict
resolution against everything merged so far, append, train every ``period`` rollouts,
checkpoints. What differs from an online run, and why:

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

from .checkpoint import save_checkpoint
from .collect import RolloutData
from .data_filter import SafetyFilter
from .dataset import Dataset, Status
from .loop import TrainingResult, start_run
from .merge import merge_rollout
from .methods import MethodConfig, method_config, safety_filter
from .policy import MLPPolicy

__all__ = ["offline_filter", "recorded_rollouts", "run_offline_training"]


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


def run_offline_training(recording: Dataset, cfg: MethodConfig | str, seed: int = 0, *,
                         checkpoint_dir: str | Path | None = None, checkpoint_every: int = 100,
                         resume: bool = True, period: int | None = None, policy_kwargs:
                         dict[str, Any] | None = None,
                         callback: Callable[[int, MLPPolicy, dict[str, Any]], None] | None = None,
                         run_info: dict[str, Any] | None = None) -> TrainingResult:
    """Train a novice on the rollouts of ``recording`` replayed in recording order.

    Args:
        recording: the recorded dataset (see module doc for which rows are used).
        cfg: method (``use_filter`` and ``use_resolver`` matter; the control rule does not).
        seed: policy initialisation and minibatches.
        checkpoint_dir, checkpoint_every, resume, run_info: as :func:`megadagger.il.run_training`.
        period: train after every ``period`` rollouts (and after the last); default: 1 with
            ``cfg.train_every == "rollout"``, else the number of distinct experts recorded
            (the online run's iteration of M rollouts).
        policy_kwargs: extra :class:`MLPPolicy` arguments (e.g. ``obs_spec``).
        callback: ``callback(rollouts_done, policy, record)`` after each rollout.

    Returns:
        the trained policy, the merged dataset (statuses and relabels of this method; the
        recording's extras), the
        per-rollout history (same records as an online run's log) and the rollout count.
    """
    ros = recorded_rollouts(recording)
    n = len(ros)
    cfg = (method_config(cfg) if isinstance(cfg, str) else cfg).resolved(n)
    if cfg.record_novice_steps or cfg.sample_weights != "uniform":
        raise ValueError(f"method {cfg.name!r} learns from the novice's own steps and weights them "
                         "against interventions; an offline replay keeps only the expert's steps "
                         "(record_novice_steps and sample_weights have no offline meaning)")
    if cfg.control == "novelty":
        raise ValueError(f"method {cfg.name!r} is robot-gated: the novice asks for help while it "
                         "drives, which a recording cannot replay")
    run = start_run(recording.obs_dim, recording.act_dim, cfg, seed, n,
                    checkpoint_dir=checkpoint_dir, resume=resume, policy_kwargs=policy_kwargs,
                    train_config={"offline": True}, run_info=run_info,
                    extras=recording.extras)
    policy, trainer, ds, rng, history, start = (run.policy, run.trainer, run.dataset, run.rng,
                                                run.history, run.rollouts_done)
    root = Path(checkpoint_dir) if checkpoint_dir is not None else None
    if period is None:
        experts = {int(ro.meta.get("expert_id", 0)) for ro in ros}
        period = 1 if cfg.train_every == "rollout" else max(1, len(experts))
    flt = safety_filter(cfg)
    for r in range(start, n):
        ro = ros[r]
        if cfg.use_filter:
            ro.status = offline_filter(ro.safety, flt, ro.meta.get("outcome"))
        if cfg.random_truncation:  # the control keeps as many samples as the filter would
            ro.meta["filter_would_keep"] = int(
                (offline_filter(ro.safety, flt, ro.meta.get("outcome")) == Status.KEPT).sum())
        ro.meta["num_recorded"] = len(ro)
        ro.meta["num_kept"] = int((ro.status == Status.KEPT).sum())
        info = merge_rollout(ds, ro, cfg, r, rng)
        ds.add_rollout({**ro.meta, "rollout_id": r,
                        "recorded_rollout_id": ro.meta.get("rollout_id", r)})
        loss = float("nan")
        if (r + 1) % period == 0 or r + 1 == n:
            obs, act = ds.training_view()
            if len(obs):
                loss = trainer.update(obs, act, cfg.updates_per_round, cache_key=ds.version)
        record = {"rollout": r, **ro.meta, "loss": loss,
                  "dataset_kept": int(ds.training_rows().size), "resolver": info}
        history.append(record)
        if callback is not None:
            callback(r + 1, policy, record)
        if root is not None and ((r + 1) % checkpoint_every == 0 or r + 1 == n):
            save_checkpoint(root, r + 1, policy, trainer, ds, rng, cfg, seed, history, run_info)
    return TrainingResult(policy, ds, history, n)
