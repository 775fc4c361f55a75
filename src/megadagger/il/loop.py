"""The interactive training loop (Algorithm 1 of the paper, generalised) and the start of a run.

:func:`run_training` trains a novice with a method of :mod:`megadagger.il.methods` on the
rollouts of a :class:`RolloutSource`: collected live on any
:class:`~megadagger.il.interfaces.InteractiveTask` (:class:`LiveRollouts`), or replayed from a
recording (:class:`megadagger.il.offline.ReplayedRollouts`). It is the one training loop::

    for rollout r = 0 .. num_rollouts-1:
        expert  = schedule(r)                     # all in turn, one expert, or blocks
        D_j     = collect_rollout(task, novice, expert, control, filter)   # or: replay rollout r
        D       = merge_rollout(D, D_j)           # random truncation, conflict resolution, append
        if it is time to train: novice <- Adam on D (updates_per_round steps)
        checkpoint every `checkpoint_every` rollouts (atomic; resumable bit for bit)

Episode seeds are ``seed * 1_000_003 + r`` (or ``r mod episode_seed_period``, :func:`~megadagger.il.methods.episode_seed`), so a resumed run replays the same episodes.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .checkpoint import check_resumable, find_checkpoint, save_checkpoint
from .collect import RolloutData, collect_rollout
from .dataset import Dataset, Status
from .ensemble import EnsemblePolicy, EnsembleTrainer
from .expertise import expert_reliability, expert_residuals, reliability_weights
from .gate import NoveltyGate, novelty_threshold
from .interfaces import InteractiveTask, policy_card_kwargs, task_extras
from .merge import merge_rollout
from .methods import (
    MethodConfig,
    MethodConfigError,
    control_rule,
    episode_seed,
    expert_for_rollout,
    outcome_cut,
    prepare_method,
    safety_filter,
)
from .policy import MLPPolicy
from .trainer import Trainer, intervention_weights

__all__ = ["LiveRollouts", "RolloutSource", "RunState", "TrainingResult", "resolver_embedding",
           "run_training", "start_run",
           "novice_novelty_threshold", "novice_reliability", "training_period", "training_weights"]


@dataclass
class TrainingResult:
    """What a run ends with: the novice, D (every sample with its status), one history record
    per rollout, and the number of rollouts done."""

    policy: MLPPolicy | EnsemblePolicy
    dataset: Dataset
    history: list[dict[str, Any]] = field(default_factory=list)
    rollouts_done: int = 0


@dataclass
class RunState:
    """Where a training run starts: fresh, or from its newest intact checkpoint."""

    policy: MLPPolicy | EnsemblePolicy
    trainer: Trainer | EnsembleTrainer
    dataset: Dataset
    rng: np.random.Generator
    history: list[dict[str, Any]]
    rollouts_done: int


def start_run(obs_dim: int, act_dim: int, cfg: MethodConfig, seed: int, num_rollouts: int, *,
              checkpoint_dir: str | os.PathLike[str] | None = None, resume: bool = True,
              policy_kwargs: dict[str, Any] | None = None,
              train_config: dict[str, Any] | None = None,
              run_info: dict[str, Any] | None = None,
              extras: dict[str, Any] | None = None) -> RunState:
    """The novice, trainer, dataset, run generator and history a run (online or offline) starts
    from: new ones seeded by ``seed``, or, with ``resume``, those of the newest intact checkpoint
    in ``checkpoint_dir`` (:func:`~megadagger.il.checkpoint.find_checkpoint`; broken newer ones
    are skipped with a warning), checked by :func:`~megadagger.il.checkpoint.check_resumable`
    to belong to this configuration and task (``run_info``). ``extras``: the per-sample extras a
    new dataset declares (the task's)."""
    torch.manual_seed(seed)
    policy: MLPPolicy | EnsemblePolicy
    trainer: Trainer | EnsembleTrainer
    if cfg.ensemble_size > 1:  # the heads are initialised one after the other from this seed
        policy = EnsemblePolicy(obs_dim, act_dim, cfg.hidden, normalization=cfg.normalization,
                                scale=cfg.norm_scale, heads=cfg.ensemble_size,
                                **(policy_kwargs or {}))
        trainer = EnsembleTrainer(policy, lr=cfg.lr, batch_size=cfg.batch_size, seed=seed,
                                  device=cfg.device)
    else:
        policy = MLPPolicy(obs_dim, act_dim, cfg.hidden, normalization=cfg.normalization,
                           scale=cfg.norm_scale, **(policy_kwargs or {}))
        trainer = Trainer(policy, lr=cfg.lr, batch_size=cfg.batch_size, seed=seed,
                          device=cfg.device)
    policy.train_config = cfg.to_json() | {"seed": seed} | (train_config or {})
    run = RunState(policy, trainer, Dataset(obs_dim, act_dim, extras=extras),
                   np.random.default_rng(seed), [], 0)
    root = Path(checkpoint_dir) if checkpoint_dir is not None else None
    ck = find_checkpoint(root, device=cfg.device) if root is not None and resume else None
    if ck is not None:
        check_resumable(ck, cfg, seed, num_rollouts, run_info)
        policy.load_state_dict(ck.policy.state_dict())
        trainer.load_state_tensors(ck.trainer_tensors, ck.state["trainer"])
        run.dataset = ck.dataset
        run.rng.bit_generator.state = ck.state["rng"]
        run.history = ck.history
        run.rollouts_done = ck.rollouts_done
    return run


def training_period(cfg: MethodConfig, num_experts: int) -> int:
    """Train every this many rollouts: 1 with ``train_every="rollout"``, else one iteration
    (one rollout per expert; 1 with a single expert)."""
    if cfg.train_every == "rollout" or cfg.experts == "single":
        return 1
    return num_experts


def training_weights(cfg: MethodConfig, ds: Dataset,
                     reliability: np.ndarray | None = None) -> np.ndarray | None:
    """The minibatch weights of ``ds``'s training view under ``cfg``, ``(K,)`` in training-view
    order: ``None`` (uniform draws) with ``cfg.sample_weights == "uniform"``; IWR
    (``"intervention"``): :func:`~megadagger.il.trainer.intervention_weights` of the rows'
    ``expert_in_control``; ILEED-style (``"reliability"``):
    :func:`~megadagger.il.expertise.reliability_weights` of the rows' ``expert_id`` with the
    experts' ``reliability`` ``(num_experts,)`` (``None``: all 1)."""
    if cfg.sample_weights == "uniform":
        return None
    rows = ds.training_rows()
    if cfg.sample_weights == "reliability":
        return reliability_weights(ds.column("expert_id")[rows],
                                   np.ones(0) if reliability is None else reliability)
    return intervention_weights(ds.column("expert_in_control")[rows])


def novice_reliability(policy: Any, ds: Dataset, floor: float, num_experts: int = 0) -> np.ndarray:
    """Each expert's reliability under the current novice, ``(K,)`` float64 in ``[floor, 1]``
    with ``K = max(num_experts, largest expert id in the training view + 1)``: the novice's
    mean squared residual on each expert's labels in ``ds``'s training view
    (:func:`~megadagger.il.expertise.expert_residuals`) turned into inverse-variance
    reliabilities (:func:`~megadagger.il.expertise.expert_reliability`; 1 for an expert
    without samples)."""
    rows = ds.training_rows()
    ids = ds.column("expert_id")[rows]
    k = max(int(num_experts), int(ids.max()) + 1 if ids.size else 0)
    if ids.size == 0:
        return np.ones(k, np.float64)
    obs, labels = ds.training_view()
    mse, _ = expert_residuals(np.asarray(policy.predict(obs)), labels, ids, k)
    return expert_reliability(mse, floor)


def novice_novelty_threshold(policy: EnsemblePolicy, ds: Dataset, rate: float) -> float:
    """The robot-gated methods' novelty threshold after an update:
    :func:`~megadagger.il.gate.novelty_threshold` at ``rate`` of ``policy``'s novelty over the
    states of ``ds`` the novice drove in (``expert_in_control`` False, whatever their status),
    or over all of ``ds``'s states while it holds none (0.0 for an empty dataset)."""
    own = ~ds.column("expert_in_control")
    obs = ds.column("obs")
    states = obs[own] if own.any() else obs
    if states.shape[0] == 0:
        return 0.0
    return novelty_threshold(np.asarray(policy.novelty(states)), rate)


def resolver_embedding(cfg: MethodConfig, policy: Any) -> Callable[[np.ndarray], np.ndarray] | None:
    """The feature map the resolver compares samples with: the novice's ``features`` (its last
    hidden layer, recomputed by each call with the weights of that moment) under
    ``cfg.resolver_features = "novice"``, else None (the observations themselves)."""
    if not (cfg.use_resolver and cfg.resolver_features == "novice"):
        return None
    embed = getattr(policy, "features", None)
    if embed is None:
        raise MethodConfigError(f"MethodConfig.resolver_features = 'novice' needs a novice with "
                                f"features(); {type(policy).__name__} has none")
    return embed


class RolloutSource:
    """Where the rollouts of a training run come from: what :func:`run_training` needs besides
    the method.

    Two sources: :class:`LiveRollouts` (each rollout collected now, on an
    :class:`InteractiveTask`, the novice in the loop) and
    :class:`megadagger.il.offline.ReplayedRollouts` (the rollouts of a recording, replayed in
    recording order through the offline filter). Attributes: ``obs_dim``, ``act_dim``;
    ``task``: what :func:`~megadagger.il.methods.prepare_method` fills the configuration in for
    (``None``: nothing); ``num_rollouts``: the run's length if the source fixes it, else ``None``;
    ``num_experts``: how many experts label its rollouts.
    """

    obs_dim: int
    act_dim: int
    task: Any = None
    num_rollouts: int | None = None
    num_experts: int = 0  # experts whose labels the rollouts carry (0: unknown)

    def start_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :func:`start_run` (``extras``, ``policy_kwargs``,
        ``train_config``)."""
        return {}

    def period(self, cfg: MethodConfig) -> int:
        """Train every this many rollouts (:func:`training_period`)."""
        raise NotImplementedError

    def check(self, cfg: MethodConfig) -> None:
        """Refuse (ValueError) a method this source cannot serve, before anything is written."""

    def begin(self, cfg: MethodConfig, policy: Any, history: list[dict[str, Any]]) -> None:
        """Called once before the first rollout of this call, with the run's prepared
        configuration, its novice and the history so far (non-empty on a resume)."""

    def updated(self, cfg: MethodConfig, policy: Any, ds: Dataset) -> None:
        """Called after each update of the novice."""

    def record_fields(self) -> dict[str, Any]:
        """Fields the source adds to each rollout's history record."""
        return {}

    def rollout(self, r: int, cfg: MethodConfig, policy: MLPPolicy, seed: int,
                rng: np.random.Generator) -> RolloutData:
        """Rollout ``r`` (0-based): its samples with their statuses after the data filter and
        ``meta`` holding at least ``num_kept``."""
        raise NotImplementedError

    def record(self, r: int, ro: RolloutData) -> dict[str, Any]:
        """The rollout record stored in the dataset for rollout ``r``."""
        return {"rollout_id": r, **ro.meta}


class LiveRollouts(RolloutSource):
    """Rollouts collected live on ``task``: the schedule's expert supervises, the method's
    control rule decides who drives, the data filter stops and cuts
    (:func:`~megadagger.il.collect.collect_rollout`)."""

    def __init__(self, task: InteractiveTask) -> None:
        self.task = task
        self.obs_dim, self.act_dim = task.obs_dim, task.act_dim
        self.num_experts = task.num_experts

    def check(self, cfg: MethodConfig) -> None:
        if cfg.oracle_drop_flagged and not callable(getattr(self.task, "episode_flagged", None)):
            raise MethodConfigError("MethodConfig.oracle_drop_flagged needs a task with episode_flagged(); "
                                    f"{type(self.task).__name__} has none")

    def start_kwargs(self) -> dict[str, Any]:
        return {"extras": task_extras(self.task),
                "policy_kwargs": policy_card_kwargs(self.task)}  # e.g. the observation layout

    def period(self, cfg: MethodConfig) -> int:
        return training_period(cfg, self.task.num_experts)

    def begin(self, cfg: MethodConfig, policy: Any, history: list[dict[str, Any]]) -> None:
        self.control = control_rule(cfg, policy)
        self.gated = isinstance(self.control, NoveltyGate)
        if self.gated:  # the threshold in force after the last rollout done (0 before any update)
            self.control.threshold = float(history[-1].get("novelty_threshold", 0.0)) if history else 0.0
        self.flt = safety_filter(cfg) if cfg.use_filter else outcome_cut(cfg)

    def updated(self, cfg: MethodConfig, policy: Any, ds: Dataset) -> None:
        if self.gated:
            assert isinstance(policy, EnsemblePolicy)
            self.control.threshold = novice_novelty_threshold(policy, ds, cfg.query_rate)

    def record_fields(self) -> dict[str, Any]:
        # robot-gated: the novelty threshold in force after this rollout (a resume reads it back)
        return {"novelty_threshold": self.control.threshold} if self.gated else {}

    def rollout(self, r: int, cfg: MethodConfig, policy: MLPPolicy, seed: int,
                rng: np.random.Generator) -> RolloutData:
        task, control, flt = self.task, self.control, self.flt
        expert = expert_for_rollout(cfg, r, task.num_experts)
        control.begin_rollout(r)
        ro = collect_rollout(task, policy, expert, control, seed=episode_seed(cfg, seed, r), rng=rng,
                             safety_filter=flt,
                             shadow_filter=safety_filter(cfg) if cfg.random_truncation else None,
                             max_steps=cfg.max_steps, gate_compares=cfg.gate_compares)
        if cfg.oracle_drop_flagged:
            drop_flagged_episode(ro, task)
        return ro


def drop_flagged_episode(ro: RolloutData, task: InteractiveTask) -> bool:
    """The oracle of ``MethodConfig.oracle_drop_flagged``: if ``task.episode_flagged()`` says the
    episode just collected had bad expert labels, every kept sample of ``ro`` becomes
    ``Status.ORACLE_DROPPED`` and ``ro.meta["num_kept"]`` 0 (in place). Returns the flag; the
    rollout record gets it as ``oracle_flagged``. The task's hook is checked by
    :meth:`LiveRollouts.check` before the run starts."""
    flag = bool(task.episode_flagged())  # type: ignore[attr-defined]
    if flag:
        ro.status[ro.status == Status.KEPT] = Status.ORACLE_DROPPED
        ro.meta["num_kept"] = 0
    ro.meta["oracle_flagged"] = flag
    return flag


def run_training(source: RolloutSource | InteractiveTask, cfg: MethodConfig | str,
                 num_rollouts: int | None = None, seed: int = 0,
                 *, checkpoint_dir: str | os.PathLike[str] | None = None,
                 checkpoint_every: int = 100, resume: bool = True,
                 callback: Callable[[int, Any, dict[str, Any]], None] | None = None,
                 run_info: dict[str, Any] | None = None) -> TrainingResult:
    """Train a novice with method ``cfg`` on the rollouts of ``source``: the one training loop.

    Per rollout: the source's rollout (filtered), :func:`~megadagger.il.merge.merge_rollout`
    (random truncation, conflict resolution, append), an update every ``source.period(cfg)``
    rollouts and after the last (none after a rollout that kept nothing if
    ``cfg.skip_update_if_nothing_kept``), the callback, a checkpoint.

    Args:
        source: a :class:`RolloutSource` (:class:`LiveRollouts`,
            :class:`~megadagger.il.offline.ReplayedRollouts`), or an :class:`InteractiveTask`
            (deterministic given the episode seed), which is collected live.
        cfg: a :class:`MethodConfig` or a key of :data:`~megadagger.il.methods.METHODS`;
            prepared by :func:`~megadagger.il.methods.prepare_method` (an unset
            ``mixture_rollouts`` becomes ``num_rollouts``, unset ``gate_thresholds`` the
            task's).
        num_rollouts: the run's length; default (``None``) the source's (a recording's count).
        seed: run seed: policy initialisation, minibatches, mixture draws, episode seeds.
        checkpoint_dir: if given, an atomic checkpoint is written every ``checkpoint_every``
            rollouts (and at the end); with ``resume`` a run continues from the newest intact
            one and gives the same result as an uninterrupted run.
        callback: ``callback(rollouts_done, policy, record)`` after each rollout (e.g. evaluation).
        run_info: JSON-able description of what is trained on (task, experts), saved in each
            checkpoint; a resume with a different one is refused.
    """
    if not isinstance(source, RolloutSource):
        source = LiveRollouts(source)
    if num_rollouts is None:
        if source.num_rollouts is None:
            raise ValueError("run_training: num_rollouts is required for a live source")
        num_rollouts = source.num_rollouts
    cfg = prepare_method(cfg, task=source.task, rollouts=num_rollouts)  # resolve, then fill in
    source.check(cfg)  # refuses a method the source cannot serve before anything is written
    run = start_run(source.obs_dim, source.act_dim, cfg, seed, num_rollouts,
                    checkpoint_dir=checkpoint_dir, resume=resume, run_info=run_info,
                    **source.start_kwargs())
    policy, trainer, ds, rng, history = run.policy, run.trainer, run.dataset, run.rng, run.history
    root = Path(checkpoint_dir) if checkpoint_dir is not None else None
    source.begin(cfg, policy, history)
    period = source.period(cfg)
    # ILEED-style: the experts' reliabilities in force (re-estimated after each update; a resume
    # reads back those recorded with the last rollout done)
    weighted = cfg.sample_weights == "reliability"
    num_experts = source.num_experts
    reliability = np.asarray(history[-1].get("reliability", []) if history else [], np.float64)
    embed = resolver_embedding(cfg, policy)
    for r in range(run.rollouts_done, num_rollouts):
        ro = source.rollout(r, cfg, policy, seed, rng)
        info = merge_rollout(ds, ro, cfg, r, rng, embed)
        ds.add_rollout(source.record(r, ro))
        loss = float("nan")
        skip = cfg.skip_update_if_nothing_kept and ro.meta["num_kept"] == 0
        if ((r + 1) % period == 0 or r + 1 == num_rollouts) and not skip:
            obs, act = ds.training_view()
            loss = trainer.update(obs, act, cfg.updates_per_round, cache_key=ds.version,
                                  weights=training_weights(cfg, ds, reliability))
            if weighted:
                reliability = novice_reliability(policy, ds, cfg.reliability_floor, num_experts)
            source.updated(cfg, policy, ds)
        record = {"rollout": r, **ro.meta, "loss": loss,
                  "dataset_kept": int(ds.training_rows().size), "resolver": info, **source.record_fields()}
        if weighted:  # per expert, the reliabilities the next update draws with
            record["reliability"] = [float(x) for x in reliability]
        history.append(record)
        if callback is not None:
            callback(r + 1, policy, record)
        if root is not None and ((r + 1) % checkpoint_every == 0 or r + 1 == num_rollouts):
            save_checkpoint(root, r + 1, policy, trainer, ds, rng, cfg, seed, history, run_info)
    return TrainingResult(policy, ds, history, num_rollouts)
