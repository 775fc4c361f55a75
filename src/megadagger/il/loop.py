"""The interactive training loop (Algorithm 1 of the paper, generalised) and the start of a run.

:func:`run_training` trains a novice on any :class:`~megadagger.il.interfaces.InteractiveTask`
with a method of :mod:`megadagger.il.methods`::

    for rollout r = 0 .. num_rollouts-1:
        expert  = schedule(r)                     # all in turn, one expert, or blocks
        D_j     = collect_rollout(task, novice, expert, control, filter)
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
from .collect import collect_rollout
from .dataset import Dataset
from .ensemble import EnsemblePolicy, EnsembleTrainer
from .gate import NoveltyGate, novelty_threshold
from .interfaces import InteractiveTask, policy_card_kwargs, task_extras
from .merge import merge_rollout
from .methods import (
    MethodConfig,
    config_for_task,
    control_rule,
    episode_seed,
    expert_for_rollout,
    method_config,
    outcome_cut,
    safety_filter,
)
from .policy import MLPPolicy
from .trainer import Trainer, intervention_weights

__all__ = ["RunState", "TrainingResult", "novice_novelty_threshold", "run_training", "start_run",
           "training_period", "training_weights"]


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


def training_weights(cfg: MethodConfig, ds: Dataset) -> np.ndarray | None:
    """The minibatch weights of ``ds``'s training view under ``cfg``, ``(K,)`` in training-view
    order: ``None`` (uniform draws) unless ``cfg.sample_weights == "intervention"`` (IWR:
    :func:`~megadagger.il.trainer.intervention_weights` of the rows' ``expert_in_control``)."""
    if cfg.sample_weights == "uniform":
        return None
    return intervention_weights(ds.column("expert_in_control")[ds.training_rows()])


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


def run_training(task: InteractiveTask, cfg: MethodConfig | str, num_rollouts: int, seed: int = 0,
                 *, checkpoint_dir: str | os.PathLike[str] | None = None,
                 checkpoint_every: int = 100, resume: bool = True,
                 callback: Callable[[int, Any, dict[str, Any]], None] | None = None,
                 run_info: dict[str, Any] | None = None) -> TrainingResult:
    """Train a novice on ``task`` with method ``cfg`` for ``num_rollouts`` rollouts.

    Args:
        task: any :class:`InteractiveTask` (deterministic given the episode seed).
        cfg: a :class:`MethodConfig` or a key of :data:`~megadagger.il.methods.METHODS`;
            an unset ``mixture_rollouts`` becomes ``num_rollouts``, unset ``gate_thresholds``
            the task's (:func:`~megadagger.il.methods.config_for_task`).
        seed: run seed: policy initialisation, minibatches, mixture draws, episode seeds.
        checkpoint_dir: if given, an atomic checkpoint is written every ``checkpoint_every``
            rollouts (and at the end); with ``resume`` a run continues from the newest intact
            one and gives the same result as an uninterrupted run.
        callback: ``callback(rollouts_done, policy, record)`` after each rollout (e.g. evaluation).
        run_info: JSON-able description of what is trained on (task, experts), saved in each
            checkpoint; a resume with a different one is refused.
    """
    cfg = (method_config(cfg) if isinstance(cfg, str) else cfg).resolved(num_rollouts)
    cfg = config_for_task(cfg, task)  # the task's gate thresholds where cfg leaves them open
    run = start_run(task.obs_dim, task.act_dim, cfg, seed, num_rollouts,
                    checkpoint_dir=checkpoint_dir, resume=resume, run_info=run_info,
                    extras=task_extras(task),
                    policy_kwargs=policy_card_kwargs(task))  # e.g. the observation layout
    policy, trainer, ds, rng, history = run.policy, run.trainer, run.dataset, run.rng, run.history
    root = Path(checkpoint_dir) if checkpoint_dir is not None else None
    control = control_rule(cfg, policy)
    gated = isinstance(control, NoveltyGate)
    if gated:  # the threshold in force after the last rollout done (0 before any update)
        control.threshold = float(history[-1].get("novelty_threshold", 0.0)) if history else 0.0
    flt = safety_filter(cfg) if cfg.use_filter else outcome_cut(cfg)
    period = training_period(cfg, task.num_experts)
    for r in range(run.rollouts_done, num_rollouts):
        expert = expert_for_rollout(cfg, r, task.num_experts)
        control.begin_rollout(r)
        ro = collect_rollout(task, policy, expert, control, seed=episode_seed(cfg, seed, r), rng=rng,
                             safety_filter=flt,
                             shadow_filter=safety_filter(cfg) if cfg.random_truncation else None,
                             max_steps=cfg.max_steps, gate_compares=cfg.gate_compares)
        info = merge_rollout(ds, ro, cfg, r, rng)
        ds.add_rollout({"rollout_id": r, **ro.meta})
        loss = float("nan")
        skip = cfg.skip_update_if_nothing_kept and ro.meta["num_kept"] == 0
        if ((r + 1) % period == 0 or r + 1 == num_rollouts) and not skip:
            obs, act = ds.training_view()
            loss = trainer.update(obs, act, cfg.updates_per_round, cache_key=ds.version,
                                  weights=training_weights(cfg, ds))
            if gated:
                assert isinstance(policy, EnsemblePolicy)
                control.threshold = novice_novelty_threshold(policy, ds, cfg.query_rate)
        record = {"rollout": r, **ro.meta, "loss": loss,
                  "dataset_kept": int(ds.training_rows().size), "resolver": info}
        if gated:
            record["novelty_threshold"] = control.threshold
        history.append(record)
        if callback is not None:
            callback(r + 1, policy, record)
        if root is not None and ((r + 1) % checkpoint_every == 0 or r + 1 == num_rollouts):
            save_checkpoint(root, r + 1, policy, trainer, ds, rng, cfg, seed, history, run_info)
    return TrainingResult(policy, ds, history, num_rollouts)
