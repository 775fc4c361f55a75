"""BC, DAgger, HG-DAgger, HG-DAgger + filter and MEGA-DAgger as configurations of one loop.

:class:`MethodConfig` names the pieces (control rule, filter, random-truncation control,
resolver, expert schedule, training cadence); :func:`run_training` is the single loop
(Algorithm 1 of the paper, generalised):

    for rollout r = 0 .. num_rollouts-1:
        expert  = schedule(r)                     # round-robin (paper) or blocks (authors)
        D_j     = collect_rollout(task, novice, expert, control, filter)
        D_j     = random_truncation(D_j)          # only the paper's Fig. 5 control
        D, D_j  = resolve_conflicts(D_j, D)       # MEGA-DAgger only
        D       = D u D_j                         # raw log keeps dropped samples with reasons
        if train_every == "rollout" or r % M == M-1: train novice on D (updates_per_round steps)
        checkpoint every `checkpoint_every` rollouts (atomic; resumable bit-for-bit)

Episode seeds are ``seed * 1_000_003 + r`` so a resumed run replays the same episodes.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from safetensors.torch import save_file

from .checkpoint import CheckpointError, checkpoint_rollouts, find_checkpoint
from .collect import RolloutData, collect_rollout
from .conflict import resolve_conflicts
from .data_filter import SafetyFilter, random_truncation
from .dataset import Dataset, Status
from .gate import AlwaysExpert, BetaMixture, ControlRule, LinearSchedule, ThresholdGate
from .interfaces import InteractiveTask, policy_card_kwargs
from .policy import MLPPolicy
from .trainer import Trainer

__all__ = ["MethodConfig", "METHODS", "RunState", "start_run", "TrainingResult", "checkpoint_rollouts", "expert_for_rollout",
           "run_training"]


@dataclass
class MethodConfig:
    """Every knob of a method. Defaults are the paper's; comments give the authors' values."""

    name: str = "mega-dagger"
    control: Literal["expert", "mixture", "gate"] = "gate"
    gate_thresholds: tuple[float, ...] = (0.1, 1.0)  # |d steer| rad, |d speed| m/s
    mixture_start: float = 1.0  # DAgger phi: linear from start to end over mixture_rollouts
    mixture_end: float = 0.0
    mixture_rollouts: int = 1000
    use_filter: bool = True
    filter_threshold: float = 0.0  # authors: -0.1
    filter_beta: int = 70
    filter_check_all_steps: bool = False
    filter_truncate_on_outcomes: tuple[str, ...] = ()  # authors: also cut after collisions
    random_truncation: bool = False  # the paper's Fig. 5 control (no filter, random cut)
    use_resolver: bool = True
    epsilon: float = 0.95  # authors' code: 0.9995 on raw ranges
    # False: conflict resolution relabels only the new rollout's samples (each takes its group
    # winner's label, stored or new) and never rewrites a stored label, so labels stop churning.
    # Not in the paper (an ablation of the decline; docs/learning.md). Default: the paper.
    relabel_stored: bool = True
    omega_weights: tuple[float, float] = (1.0, 1.0)
    experts: Literal["round_robin", "blocks", "single"] = "round_robin"  # authors: blocks
    expert_block: int = 210  # rollouts per expert with experts="blocks"
    single_expert: int = 0
    train_every: Literal["rollout", "iteration"] = "iteration"  # authors: rollout
    updates_per_round: int = 1000
    batch_size: int = 64
    lr: float = 1e-3
    hidden: tuple[int, ...] = (256, 256)
    normalization: Literal["none", "scale", "standardize"] = "none"
    norm_scale: float = 1.0
    max_steps: int = 100_000
    device: str = "cpu"

    def with_(self, **kw: Any) -> MethodConfig:
        d = asdict(self)
        d.update(kw)
        return MethodConfig(**d)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> MethodConfig:
        d = dict(d)
        for k in ("gate_thresholds", "filter_truncate_on_outcomes", "omega_weights", "hidden"):
            d[k] = tuple(d[k])
        return cls(**d)


METHODS: dict[str, MethodConfig] = {
    "bc": MethodConfig(name="bc", control="expert", use_filter=False, use_resolver=False),
    "dagger": MethodConfig(name="dagger", control="mixture", use_filter=False,
                           use_resolver=False),
    "hg-dagger": MethodConfig(name="hg-dagger", use_filter=False, use_resolver=False),
    "hg-dagger-filter": MethodConfig(name="hg-dagger-filter", use_resolver=False),
    "hg-dagger-random-trunc": MethodConfig(name="hg-dagger-random-trunc", use_filter=False,
                                           random_truncation=True, use_resolver=False),
    "mega-dagger": MethodConfig(name="mega-dagger"),
}


def expert_for_rollout(cfg: MethodConfig, r: int, num_experts: int) -> int:
    """Which expert supervises rollout ``r`` (0-based)."""
    if cfg.experts == "single":
        return cfg.single_expert
    if cfg.experts == "blocks":
        return (r // cfg.expert_block) % num_experts
    return r % num_experts


def _control_rule(cfg: MethodConfig) -> ControlRule:
    if cfg.control == "expert":
        return AlwaysExpert()
    if cfg.control == "mixture":
        return BetaMixture(LinearSchedule(cfg.mixture_start, cfg.mixture_end,
                                          cfg.mixture_rollouts))
    return ThresholdGate(cfg.gate_thresholds)


def _filter(cfg: MethodConfig) -> SafetyFilter:
    return SafetyFilter(cfg.filter_threshold, cfg.filter_beta, cfg.filter_check_all_steps,
                        tuple(cfg.filter_truncate_on_outcomes))


@dataclass
class TrainingResult:
    policy: MLPPolicy
    dataset: Dataset
    history: list[dict[str, Any]] = field(default_factory=list)
    rollouts_done: int = 0


def _merge(ds: Dataset, ro: RolloutData, cfg: MethodConfig, r: int,
           rng: np.random.Generator) -> dict[str, Any]:
    """Random truncation, conflict resolution against the training view, append to D."""
    status = ro.status.copy()
    if cfg.random_truncation and len(ro):
        status = random_truncation(len(ro), ro.meta["filter_would_keep"], rng)
    keep = status == Status.KEPT
    new_actions = ro.action.copy()
    info: dict[str, Any] = {}
    rows_old = ds.training_rows()
    base = len(ds)
    new_rows = base + np.arange(len(ro))
    if cfg.use_resolver and keep.any() and rows_old.size:
        res = resolve_conflicts(
            ro.obs[keep], ro.safety[keep], ro.progress[keep], ro.action[keep],
            ds.column("obs")[rows_old], ds.column("safety")[rows_old],
            ds.column("progress")[rows_old], ds.column("action")[rows_old],
            epsilon=cfg.epsilon, weights=cfg.omega_weights)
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
    rows = ds.append(ro.obs, ro.action, expert_id=ro.meta["expert_id"], rollout_id=r,
                     step=ro.step, safety=ro.safety, progress=ro.progress, status=status,
                     pose=ro.pose, expert_in_control=ro.expert_in_control,
                     novice_action=ro.novice_action)
    if replaced_new is not None and replaced_new[0].size:
        ds.set_labels(replaced_new[0], new_actions[replaced_new[0] - base],
                      replaced_by=replaced_new[1], at_rollout=r)
    del rows
    return info


def _check_resumable(ck: Path, state: dict[str, Any], cfg: MethodConfig, seed: int,
                     num_rollouts: int) -> None:
    """Refuse to continue a checkpoint written by another configuration, seed or longer run."""
    # a field added after the checkpoint was written counts as its default there
    saved = {**json.loads(json.dumps(MethodConfig().to_json(), default=_json_default)),
             **state.get("config", {})}
    now = json.loads(json.dumps(cfg.to_json(), default=_json_default))
    diff = sorted(k for k in set(saved) | set(now) if k != "device" and saved.get(k) != now.get(k))
    if state.get("seed") != seed:
        diff.append(f"seed ({state.get('seed')} there, {seed} here)")
    if diff:
        raise CheckpointError(f"{ck}: checkpoint written with a different configuration ({', '.join(diff)}); "
                         "use another checkpoint directory or resume=False")
    if int(state["rollouts_done"]) > num_rollouts:
        raise CheckpointError(f"{ck}: checkpoint holds {state['rollouts_done']} rollouts, more than the "
                         f"{num_rollouts} asked for")


def _save_checkpoint(root: Path, r: int, policy: MLPPolicy, trainer: Trainer, ds: Dataset,
                     rng: np.random.Generator, cfg: MethodConfig, seed: int,
                     history: list[dict[str, Any]]) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"rollout-{r:07d}"
    tmp = root / f".tmp-rollout-{r:07d}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    policy.save(tmp / "policy")
    tensors, extra = trainer.state_tensors()
    save_file(tensors, str(tmp / "trainer.safetensors"))
    ds.save(tmp / "dataset.parquet")
    state = {"rollouts_done": r, "seed": seed, "config": cfg.to_json(), "trainer": extra,
             "rng": rng.bit_generator.state, "history": history}
    (tmp / "state.json").write_text(json.dumps(state, default=_json_default))
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    (root / "latest.tmp").write_text(final.name)
    os.replace(root / "latest.tmp", root / "latest")
    return final


def _json_default(o: Any) -> Any:
    if isinstance(o, np.integer | np.floating):
        return o.item()
    raise TypeError(f"not JSON-able: {type(o)}")


@dataclass
class RunState:
    """Where a training run starts: fresh, or from its newest intact checkpoint."""

    policy: MLPPolicy
    trainer: Trainer
    dataset: Dataset
    rng: np.random.Generator
    history: list[dict[str, Any]]
    rollouts_done: int


def start_run(obs_dim: int, act_dim: int, cfg: MethodConfig, seed: int, num_rollouts: int, *,
              checkpoint_dir: str | os.PathLike[str] | None = None, resume: bool = True,
              policy_kwargs: dict[str, Any] | None = None,
              train_config: dict[str, Any] | None = None) -> RunState:
    """The novice, trainer, dataset, run generator and history a run (online or offline) starts
    from: new ones seeded by ``seed``, or, with ``resume``, those of the newest intact checkpoint
    in ``checkpoint_dir`` (:func:`~megadagger.il.checkpoint.find_checkpoint`; broken newer ones
    are skipped with a warning), checked to belong to this configuration."""
    torch.manual_seed(seed)
    policy = MLPPolicy(obs_dim, act_dim, cfg.hidden, normalization=cfg.normalization,
                       scale=cfg.norm_scale, **(policy_kwargs or {}))
    policy.train_config = cfg.to_json() | {"seed": seed} | (train_config or {})
    trainer = Trainer(policy, lr=cfg.lr, batch_size=cfg.batch_size, seed=seed, device=cfg.device)
    run = RunState(policy, trainer, Dataset(obs_dim, act_dim), np.random.default_rng(seed), [], 0)
    root = Path(checkpoint_dir) if checkpoint_dir is not None else None
    ck = find_checkpoint(root, device=cfg.device) if root is not None and resume else None
    if ck is not None:
        _check_resumable(ck.path, ck.state, cfg, seed, num_rollouts)
        policy.load_state_dict(ck.policy.state_dict())
        trainer.load_state_tensors(ck.trainer_tensors, ck.state["trainer"])
        run.dataset = ck.dataset
        run.rng.bit_generator.state = ck.state["rng"]
        run.history = ck.history
        run.rollouts_done = ck.rollouts_done
    return run


def run_training(task: InteractiveTask, cfg: MethodConfig | str, num_rollouts: int, seed: int = 0,
                 *, checkpoint_dir: str | os.PathLike[str] | None = None,
                 checkpoint_every: int = 100, resume: bool = True,
                 callback: Callable[[int, MLPPolicy, dict[str, Any]], None] | None = None
                 ) -> TrainingResult:
    """Train a novice on ``task`` with method ``cfg`` for ``num_rollouts`` rollouts.

    Args:
        task: any :class:`InteractiveTask` (deterministic given the episode seed).
        cfg: a :class:`MethodConfig` or a key of :data:`METHODS`.
        seed: run seed: policy initialisation, minibatches, mixture draws, episode seeds.
        checkpoint_dir: if given, an atomic checkpoint is written every ``checkpoint_every``
            rollouts (and at the end); with ``resume`` a run continues from ``latest`` and
            gives the same result as an uninterrupted run. A broken newest checkpoint is
            skipped with a warning (:func:`~megadagger.il.checkpoint.find_checkpoint`).
        callback: ``callback(rollouts_done, policy, record)`` after each rollout (e.g. evaluation).
    """
    cfg = METHODS[cfg] if isinstance(cfg, str) else cfg
    run = start_run(task.obs_dim, task.act_dim, cfg, seed, num_rollouts,
                    checkpoint_dir=checkpoint_dir, resume=resume,
                    policy_kwargs=policy_card_kwargs(task))  # e.g. the observation layout
    policy, trainer, ds, rng, history, start = (run.policy, run.trainer, run.dataset, run.rng,
                                                run.history, run.rollouts_done)
    root = Path(checkpoint_dir) if checkpoint_dir is not None else None
    control = _control_rule(cfg)
    flt = _filter(cfg)
    m = task.num_experts
    for r in range(start, num_rollouts):
        expert = expert_for_rollout(cfg, r, m)
        control.begin_rollout(r)
        ro = collect_rollout(task, policy, expert, control, seed=seed * 1_000_003 + r, rng=rng,
                             safety_filter=flt if cfg.use_filter else None,
                             shadow_filter=flt if cfg.random_truncation else None,
                             max_steps=cfg.max_steps)
        info = _merge(ds, ro, cfg, r, rng)
        ds.add_rollout({"rollout_id": r, **ro.meta})
        period = 1 if cfg.train_every == "rollout" else (m if cfg.experts != "single" else 1)
        loss = float("nan")
        if (r + 1) % period == 0 or r + 1 == num_rollouts:
            obs, act = ds.training_view()
            loss = trainer.update(obs, act, cfg.updates_per_round, cache_key=ds.version)
        record = {"rollout": r, **ro.meta, "loss": loss, "dataset_kept": int(
            ds.training_rows().size), "resolver": info}
        history.append(record)
        if callback is not None:
            callback(r + 1, policy, record)
        if root is not None and ((r + 1) % checkpoint_every == 0 or r + 1 == num_rollouts):
            _save_checkpoint(root, r + 1, policy, trainer, ds, rng, cfg, seed, history)
    return TrainingResult(policy, ds, history, num_rollouts)
