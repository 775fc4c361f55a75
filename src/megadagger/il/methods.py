"""The methods: BC, DAgger, HG-DAgger, HG-DAgger + filter, MEGA-DAgger, IWR, EnsembleDAgger,
ThriftyDAgger and the expertise-weighted learners (ILEED-style, with and without the filter) as
settings of one loop.

:class:`MethodConfig` names every piece a method is made of (control rule, data filter,
random-truncation control, conflict resolver, expert schedule, which steps are kept and how
they are weighted, training cadence, network and optimiser); :data:`METHODS` is the one definition of each method, with the settings the paper's
experiments use. Every entry point (``megadagger train``, the experiment protocols, people
driving with ``megadagger drive``, offline training) builds its configuration with
:func:`prepare_method`: ``METHODS[name]`` with named fields overridden, resolved for the run's
length and filled in for the task, so a method name means one algorithm everywhere.
The loop itself is :func:`megadagger.il.loop.run_training`.

A configuration is validated when it is made: an unknown field, a value outside its choices or
range, or a contradiction (e.g. the random-truncation control together with the data filter) is a
:class:`MethodConfigError` naming the field.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

import numpy as np

from .conflict import OVERWRITE_RULES, SIMILARITIES, WINNER_RULES
from .data_filter import SafetyFilter
from .gate import (
    AlwaysExpert,
    BetaMixture,
    ControlRule,
    InterventionGate,
    LinearSchedule,
    NoveltyGate,
    ThresholdGate,
    resolve_gate_thresholds,
)

__all__ = ["METHODS", "MethodConfig", "MethodConfigError", "config_for_task", "control_rule",
           "episode_seed", "expert_for_rollout", "method_config", "outcome_cut", "prepare_method",
           "safety_filter"]

_CHOICES: dict[str, tuple[str, ...]] = {
    "control": ("expert", "mixture", "gate", "novelty"),
    "experts": ("round_robin", "blocks", "single"),
    "train_every": ("rollout", "iteration"),
    "normalization": ("none", "scale", "standardize"),
    "gate_compares": ("label", "intended"),
    "sample_weights": ("uniform", "intervention", "reliability"),
    "similarity": SIMILARITIES,
    "resolver_winner": WINNER_RULES,
    "resolver_overwrite": OVERWRITE_RULES,
    "resolver_rule": ("paper", "authors"),
    "resolver_features": ("observation", "novice"),
}
_TUPLE_FIELDS = ("gate_thresholds", "filter_truncate_on_outcomes", "omega_weights", "hidden")


class MethodConfigError(ValueError):
    """A method configuration is invalid; the message names the field."""


@dataclass
class MethodConfig:
    """Every knob of a method. Defaults are the paper's; comments give the authors' values.

    Use :data:`METHODS` for the methods themselves and :meth:`with_` to change named fields.
    """

    name: str = "mega-dagger"
    # who drives: "expert" (BC), "mixture" (DAgger: expert with probability phi), "gate"
    # (HG-DAgger: the expert takes over when the novice's command is far from its own),
    # "novelty" (robot-gated, EnsembleDAgger/ThriftyDAgger: the novice asks for help when its
    # ensemble disagrees; gate.NoveltyGate; needs ensemble_size >= 2)
    control: Literal["expert", "mixture", "gate", "novelty"] = "gate"
    # per action dimension; None: the task's (config_for_task; racing: 0.1 rad, 1.0 m/s)
    gate_thresholds: tuple[float, ...] | None = None
    # what the gate compares the novice with: the expert's label (the paper), or the command the
    # expert meant before its imperfection changed it (the authors' code compared with their
    # planner's un-negated steering; the task must offer expert_intended_action())
    gate_compares: Literal["label", "intended"] = "label"
    # True (IWR): the gate still decides who drives, but every step is recorded, the novice's own
    # steps with the novice's own command as their label (gate.InterventionGate); needs the gate
    record_novice_steps: bool = False
    # the novice: one MLP (1) or an ensemble of this many MLP heads acting with their mean
    # (ensemble.EnsemblePolicy; its disagreement is the novelty of control = "novelty")
    ensemble_size: int = 1
    # control = "novelty": the target query rate alpha; after each update the novelty threshold
    # becomes the (1 - alpha) quantile of the novelty over the novice's recorded own states
    # (gate.novelty_threshold; ThriftyDAgger)
    query_rate: float = 0.1
    # control = "novelty": the risk test, in the task's safety-score units: the novice also
    # asks for help when the last transition's sigma fell below this (None: no risk test)
    risk_sigma: float | None = None
    # control = "novelty": EnsembleDAgger's safety test, the novice acts only where its command
    # is within gate_thresholds of the expert's (False: ThriftyDAgger, the expert only answers
    # queries; the agreement is then needed to hand control back)
    gate_discrepancy: bool = False
    # control = "novelty": train on the novice's own steps with the expert's label
    # (EnsembleDAgger) or only log them as NOT_LABELLED (ThriftyDAgger)
    train_on_novice_steps: bool = False
    mixture_start: float = 1.0  # DAgger phi: linear from start to end over mixture_rollouts
    mixture_end: float = 0.0
    mixture_rollouts: int | None = None  # None: the run's length
    use_filter: bool = True
    filter_threshold: float = 0.0  # authors: -0.1
    filter_beta: int = 70
    filter_check_all_steps: bool = False
    filter_truncate_on_outcomes: tuple[str, ...] = ()  # authors: also cut after collisions
    # True: the cut after those outcomes applies to methods without the data filter too (the
    # authors' code cut the last beta samples after every collision in every method)
    outcome_cut_without_filter: bool = False
    random_truncation: bool = False  # the paper's Fig. 5 control (no filter, random cut)
    use_resolver: bool = True
    epsilon: float = 0.95  # authors' code: 0.9995 on raw ranges
    # False: conflict resolution relabels only the new rollout's samples (each takes its group
    # winner's label, stored or new) and never rewrites a stored label, so labels stop churning.
    # Not in the paper (an ablation of the decline; docs/learning.md). Default: the paper.
    relabel_stored: bool = True
    # what "similar" means to the resolver (conflict.SIMILARITIES; docs/learning.md): "cosine"
    # on the raw observations > epsilon (the paper); "centred-cosine": the same after
    # subtracting the stored data's per-feature mean; "action-radius": standardised
    # observations closer than a radius calibrated from the experts' own labels, with
    # gate_thresholds as the action tolerance (epsilon unused). Not in the paper.
    similarity: Literal["cosine", "centred-cosine", "action-radius"] = "cosine"
    # similarity = "action-radius": the tolerated share of same-expert calibration pairs within
    # the radius whose labels differ by more than gate_thresholds (conflict.calibrate_radius)
    radius_mismatch: float = 0.05
    # the resolver's safety term (docs/learning.md, `resolver_safety_horizon`): 0 scores each group member
    # by sigma at its own state (the paper); k > 0 by the smallest sigma of its rollout's recorded
    # samples in the k steps from it, so a label is scored by where following it led. Not in
    # the paper.
    resolver_safety_horizon: int = 0
    # how the resolver picks a group's winner (conflict.WINNER_RULES; docs/learning.md): "omega"
    # (the paper: highest safety + progress score) or "consensus" (the member closest to the
    # group's median label, in gate_thresholds units when set). Not in the paper.
    resolver_winner: Literal["omega", "consensus"] = "omega"
    # which group members take the winner's label (conflict.OVERWRITE_RULES; docs/learning.md):
    # "all" (the paper) or "conflicting", only those whose label differs from the winner's by
    # more than gate_thresholds in some dimension. Not in the paper.
    resolver_overwrite: Literal["all", "conflicting"] = "all"
    # which conflict-resolution rule runs (docs/learning.md, `resolver_rule`): "paper" (groups of
    # similar samples after the filter, the winner's label for all) or "authors", the rule of
    # the authors' released code (il.conflict_authors: each expert-labelled sample of the rollout,
    # before the filter's cut, overwrites its similar stored samples when it beats them all)
    resolver_rule: Literal["paper", "authors"] = "paper"
    # what the resolver's similarity compares (docs/learning.md, `resolver_features`): the
    # observations (the paper) or the novice's last hidden layer (MLPPolicy.features), computed
    # afresh for new and stored samples with the novice that drove the rollout, so states the
    # novice represents alike are grouped. Not in the paper.
    resolver_features: Literal["observation", "novice"] = "observation"
    omega_weights: tuple[float, float] = (1.0, 1.0)
    # an oracle, not a method (docs/learning.md, `oracle_drop_flagged`): drop every kept sample of
    # a rollout whose episode the task flags as one with bad labels (`task.episode_flagged()`;
    # the racing task: the supervising expert's undesired episode). Bounds what choosing among
    # the stored labels could gain.
    oracle_drop_flagged: bool = False
    # which expert supervises a rollout: all in turn (MEGA-DAgger), expert `single_expert` only
    # (the single-expert baselines), or blocks of `expert_block` rollouts (the authors' code)
    experts: Literal["round_robin", "blocks", "single"] = "round_robin"
    expert_block: int = 210
    # 0: rollout r has episode seed `seed * 1_000_003 + r` (its own start); k > 0: rollout r
    # replays the episode seed of rollout r mod k (the authors re-seeded at each block of 210
    # rollouts, so every block, and every expert, drove the same 210 starts)
    episode_seed_period: int = 0
    single_expert: int = 0
    # train after every rollout (the authors' code) or once per iteration of M rollouts
    train_every: Literal["rollout", "iteration"] = "rollout"
    # True: no update after a rollout that kept no sample (the authors' code skipped such rollouts:
    # no update and no checkpoint, so a run of many cut rollouts trains less)
    skip_update_if_nothing_kept: bool = False
    updates_per_round: int = 1000
    # how minibatch rows are drawn from the training view: "uniform" (every method of the paper),
    # or "intervention" (IWR): intervention and own samples each half of the draw
    # (trainer.intervention_weights), or "reliability" (ILEED-style): each sample in proportion
    # to its expert's reliability, re-estimated after each update (expertise.py)
    sample_weights: Literal["uniform", "intervention", "reliability"] = "uniform"
    # sample_weights = "reliability": the smallest reliability an expert can get, in (0, 1]
    # (r_k = max(floor, sigma_min^2 / sigma_k^2); 1 makes every weight equal)
    reliability_floor: float = 0.01
    batch_size: int = 64
    lr: float = 1e-3
    hidden: tuple[int, ...] = (256, 256)
    normalization: Literal["none", "scale", "standardize"] = "none"
    norm_scale: float = 1.0
    max_steps: int = 10_000  # per rollout
    device: str = "cpu"

    def __post_init__(self) -> None:
        for k in _TUPLE_FIELDS:
            v = getattr(self, k)
            if isinstance(v, list):
                setattr(self, k, tuple(v))
        _validate(self)

    def with_(self, **kw: Any) -> MethodConfig:
        """A copy with the named fields changed (unknown names are an error)."""
        _check_names(kw, "with_")
        d = asdict(self)
        d.update(kw)
        return MethodConfig(**d)

    def resolved(self, num_rollouts: int) -> MethodConfig:
        """The configuration a run of ``num_rollouts`` rollouts uses (``mixture_rollouts``
        filled in)."""
        if self.mixture_rollouts is not None:
            return self
        return self.with_(mixture_rollouts=int(num_rollouts))

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> MethodConfig:
        """Read :meth:`to_json` output; fields missing (older files) take their defaults."""
        if not isinstance(d, dict):
            raise MethodConfigError(f"method config must be a JSON object, got {type(d).__name__}")
        _check_names(d, "method config")
        return cls(**d)


def _check_names(kw: dict[str, Any], where: str) -> None:
    known = {f.name for f in fields(MethodConfig)}
    bad = sorted(k for k in kw if k not in known)
    if bad:
        raise MethodConfigError(f"{where}: unknown MethodConfig field(s) {bad}; known: {sorted(known)}")


def _validate(c: MethodConfig) -> None:
    def err(field: str, msg: str) -> MethodConfigError:
        return MethodConfigError(f"MethodConfig.{field} = {getattr(c, field)!r}: {msg}")

    def is_int(v: Any) -> bool:  # numpy integers too, not bools
        return isinstance(v, numbers.Integral) and not isinstance(v, bool | np.bool_)

    def is_num(v: Any) -> bool:  # finite reals, numpy scalars too, not bools
        return (isinstance(v, numbers.Real) and not isinstance(v, bool | np.bool_)
                and math.isfinite(float(v)))

    if not isinstance(c.name, str) or not c.name:
        raise err("name", "must be a non-empty string")
    for k, choices in _CHOICES.items():
        if getattr(c, k) not in choices:
            raise err(k, f"choose one of {list(choices)}")
    for k in ("use_filter", "filter_check_all_steps", "random_truncation", "use_resolver",
              "relabel_stored", "outcome_cut_without_filter", "skip_update_if_nothing_kept",
              "record_novice_steps", "gate_discrepancy", "train_on_novice_steps",
              "oracle_drop_flagged"):
        if not isinstance(getattr(c, k), bool):
            raise err(k, "must be true or false")
    if c.gate_thresholds is not None and (not c.gate_thresholds or not all(
            isinstance(t, numbers.Real) and not isinstance(t, bool) and not math.isnan(t)
            and t >= 0 for t in c.gate_thresholds)):
        raise err("gate_thresholds", "must be numbers >= 0, one per action dimension (inf "
                  "switches a dimension's test off; null: the task's)")
    for k in ("mixture_start", "mixture_end"):
        if not is_num(getattr(c, k)) or not 0.0 <= getattr(c, k) <= 1.0:
            raise err(k, "must be a probability in [0, 1]")
    if c.mixture_rollouts is not None and not (is_int(c.mixture_rollouts) and c.mixture_rollouts >= 1):
        raise err("mixture_rollouts", "must be an integer >= 1 (or null: the run's length)")
    if not is_num(c.filter_threshold):
        raise err("filter_threshold", "must be a finite number")
    for k, lo in (("filter_beta", 0), ("expert_block", 1), ("single_expert", 0), ("episode_seed_period", 0),
                  ("updates_per_round", 0), ("batch_size", 1), ("max_steps", 1),
                  ("resolver_safety_horizon", 0)):
        if not is_int(getattr(c, k)) or getattr(c, k) < lo:
            raise err(k, f"must be an integer >= {lo}")
    if not all(isinstance(o, str) for o in c.filter_truncate_on_outcomes):
        raise err("filter_truncate_on_outcomes", "must be outcome names (strings)")
    if not is_num(c.epsilon) or not -1.0 <= c.epsilon <= 1.0:
        raise err("epsilon", "must be in [-1, 1] (a cosine similarity)")
    if not is_num(c.radius_mismatch) or not 0.0 <= c.radius_mismatch < 1.0:
        raise err("radius_mismatch", "must be a share of calibration pairs in [0, 1)")
    if c.resolver_rule == "authors" and (c.similarity != "cosine" or c.resolver_winner != "omega"
                                         or c.resolver_safety_horizon
                                         or c.resolver_overwrite != "all"
                                         or c.resolver_features != "observation"):
        raise err("resolver_rule", "'authors' is the authors' own rule: it needs similarity 'cosine', "
                  "resolver_winner 'omega', resolver_overwrite 'all', resolver_features "
                  "'observation' and resolver_safety_horizon 0")
    if len(c.omega_weights) != 2 or not all(is_num(w) and w >= 0 for w in c.omega_weights) \
            or not any(c.omega_weights):
        raise err("omega_weights", "must be two non-negative numbers (safety, progress), not both 0")
    if not is_num(c.lr) or c.lr <= 0:
        raise err("lr", "must be a positive finite number")
    if not all(is_int(h) and h >= 1 for h in c.hidden):
        raise err("hidden", "must be layer widths (integers >= 1)")
    if not is_num(c.norm_scale) or c.norm_scale <= 0:
        raise err("norm_scale", "must be a positive finite number")
    if not isinstance(c.device, str) or not c.device:
        raise err("device", "must be a torch device name such as 'cpu' or 'cuda'")
    if not is_int(c.ensemble_size) or c.ensemble_size < 1:
        raise err("ensemble_size", "must be an integer >= 1 (1: a single MLP)")
    if not is_num(c.query_rate) or not 0.0 < c.query_rate < 1.0:
        raise err("query_rate", "must be a target query rate in (0, 1)")
    if not is_num(c.reliability_floor) or not 0.0 < c.reliability_floor <= 1.0:
        raise err("reliability_floor", "must be a reliability in (0, 1]")
    if c.risk_sigma is not None and not is_num(c.risk_sigma):
        raise err("risk_sigma", "must be a finite safety score or null (no risk test)")
    if c.control == "novelty" and c.ensemble_size < 2:
        raise err("ensemble_size", "control = 'novelty' needs an ensemble (ensemble_size >= 2): "
                  "its disagreement is the novelty")
    if c.record_novice_steps and c.control != "gate":
        raise err("record_novice_steps", "keeping the novice's own steps needs control = 'gate' "
                  "(the gate decides which steps are interventions)")
    if c.random_truncation and c.use_filter:
        raise err("random_truncation", "the random-truncation control replaces the data filter; "
                  "set use_filter = false with it")


#: The methods, each as the paper's experiments run it. MEGA-DAgger learns from all experts in
#: turn; the single-expert baselines from one expert (``single_expert``); every method trains
#: after each rollout and DAgger's mixture goes from expert-only to novice-only over the run.
#: IWR (Mandlekar et al. 2020) is HG-DAgger's gate with every step kept, the novice's own steps
#: labelled with its own command, and intervention and own samples balanced by weight.
#: EnsembleDAgger (Menda et al. 2019) and ThriftyDAgger (Hoque et al. 2021) are robot-gated: a
#: 5-head ensemble novice asks the expert for help where it is novel (and, EnsembleDAgger, where
#: it strays from the expert; ThriftyDAgger, where the last safety score was below 0).
#: ILEED-style (Beliaev et al. 2022): HG-DAgger's gate over all experts in turn, no conflict
#: resolution; each expert's reliability is re-estimated after every update from the novice's
#: residuals on its labels and weights its samples' draws (with and without the data filter).
METHODS: dict[str, MethodConfig] = {
    "bc": MethodConfig(name="bc", control="expert", use_filter=False, use_resolver=False,
                       experts="single"),
    "dagger": MethodConfig(name="dagger", control="mixture", use_filter=False,
                           use_resolver=False, experts="single"),
    "hg-dagger": MethodConfig(name="hg-dagger", use_filter=False, use_resolver=False,
                              experts="single"),
    "hg-dagger-filter": MethodConfig(name="hg-dagger-filter", use_resolver=False,
                                     experts="single"),
    "hg-dagger-random-trunc": MethodConfig(name="hg-dagger-random-trunc", use_filter=False,
                                           random_truncation=True, use_resolver=False,
                                           experts="single"),
    "mega-dagger": MethodConfig(name="mega-dagger"),
    "iwr": MethodConfig(name="iwr", use_filter=False, use_resolver=False, experts="single",
                        record_novice_steps=True, sample_weights="intervention"),
    "ensemble-dagger": MethodConfig(name="ensemble-dagger", control="novelty", ensemble_size=5,
                                    gate_discrepancy=True, train_on_novice_steps=True,
                                    use_filter=False, use_resolver=False, experts="single"),
    "thrifty-dagger": MethodConfig(name="thrifty-dagger", control="novelty", ensemble_size=5,
                                   risk_sigma=0.0, use_filter=False, use_resolver=False,
                                   experts="single"),
    "ileed": MethodConfig(name="ileed", use_filter=False, use_resolver=False,
                          sample_weights="reliability"),
    "ileed-filter": MethodConfig(name="ileed-filter", use_resolver=False,
                                 sample_weights="reliability"),
}


def method_config(name: str, **overrides: Any) -> MethodConfig:
    """``METHODS[name]`` with named fields overridden; an unknown name is a
    :class:`MethodConfigError` listing the methods."""
    if name not in METHODS:
        raise MethodConfigError(f"unknown method {name!r}; choose from {', '.join(METHODS)}")
    return METHODS[name].with_(**overrides) if overrides else METHODS[name]


def expert_for_rollout(cfg: MethodConfig, r: int, num_experts: int) -> int:
    """Which expert supervises rollout ``r`` (0-based)."""
    if cfg.experts == "single":
        return cfg.single_expert
    if cfg.experts == "blocks":
        return (r // cfg.expert_block) % num_experts
    return r % num_experts


def episode_seed(cfg: MethodConfig, seed: int, r: int) -> int:
    """The episode seed of rollout ``r`` (0-based) of a run with seed ``seed``."""
    k = cfg.episode_seed_period
    return seed * 1_000_003 + (r % k if k else r)


def control_rule(cfg: MethodConfig, policy: Any = None) -> ControlRule:
    """The control rule of ``cfg`` (who drives each step). ``control = "novelty"`` needs the
    novice ``policy`` (an :class:`~megadagger.il.ensemble.EnsemblePolicy`, whose ``novelty`` the
    :class:`~megadagger.il.gate.NoveltyGate` reads; its threshold starts at 0, so the expert
    drives until the loop sets it after the first update)."""
    if cfg.control == "expert":
        return AlwaysExpert()
    if cfg.control == "mixture":
        if cfg.mixture_rollouts is None:
            raise MethodConfigError("MethodConfig.mixture_rollouts is unresolved; call "
                                    "cfg.resolved(num_rollouts) first")
        return BetaMixture(LinearSchedule(cfg.mixture_start, cfg.mixture_end,
                                          cfg.mixture_rollouts))
    if cfg.gate_thresholds is None:
        raise MethodConfigError("MethodConfig.gate_thresholds is unresolved; call "
                                "config_for_task(cfg, task) first")
    if cfg.control == "novelty":
        if not callable(getattr(policy, "novelty", None)):
            raise MethodConfigError("MethodConfig.control = 'novelty' needs the novice ensemble "
                                    "(control_rule(cfg, policy) with an EnsemblePolicy)")
        return NoveltyGate(policy.novelty, cfg.gate_thresholds, discrepancy=cfg.gate_discrepancy,
                           risk_sigma=cfg.risk_sigma,
                           train_on_novice_steps=cfg.train_on_novice_steps)
    gate = ThresholdGate(cfg.gate_thresholds)
    return InterventionGate(gate) if cfg.record_novice_steps else gate


def config_for_task(cfg: MethodConfig, task: Any) -> MethodConfig:
    """``cfg`` with ``gate_thresholds`` resolved for ``task``
    (:func:`~megadagger.il.gate.resolve_gate_thresholds`: given, else the task's, else 5% of each
    action range; required by the gates and by the resolver's ``similarity="action-radius"`` and
    ``resolver_overwrite="conflicting"``, whose action tolerance they are). Runs record this
    resolved config."""
    needed = cfg.control in ("gate", "novelty") or (
        cfg.use_resolver and (cfg.similarity == "action-radius"
                              or cfg.resolver_overwrite == "conflicting"))
    return cfg.with_(gate_thresholds=resolve_gate_thresholds(task, cfg.gate_thresholds,
                                                             required=needed))


def prepare_method(method: str | MethodConfig, overrides: Mapping[str, Any] | None = None,
                   task: Any = None, rollouts: int | None = None) -> MethodConfig:
    """The configuration a run uses: resolve, then fill in for the task.

    Every entry point (``train``, ``train --dataset``, ``drive``'s training rounds, the
    protocol's training units, :func:`~megadagger.il.run_training`) builds its configuration
    here, so the same method, overrides, task and run length give the same configuration, which
    the run records (``config.json``, checkpoints). Idempotent: preparing a prepared
    configuration again with the same task and length gives it back unchanged.

    Args:
        method: a key of :data:`METHODS` or a :class:`MethodConfig`.
        overrides: named fields to change (an unknown name or a bad value is a
            :class:`MethodConfigError` naming the field).
        task: the task the run trains on; ``gate_thresholds`` left open become the task's
            (:func:`config_for_task`). ``None``: left as they are (a replay, where nobody gates).
        rollouts: the run's length; an open ``mixture_rollouts`` becomes it
            (:meth:`MethodConfig.resolved`). ``None``: left open.
    """
    cfg = method_config(method) if isinstance(method, str) else method
    if not isinstance(cfg, MethodConfig):
        raise MethodConfigError(f"method must be a method name or a MethodConfig, got "
                                f"{type(method).__name__}")
    if overrides:
        cfg = cfg.with_(**dict(overrides))
    if rollouts is not None:
        cfg = cfg.resolved(rollouts)
    if task is not None:
        cfg = config_for_task(cfg, task)
    return cfg


def safety_filter(cfg: MethodConfig) -> SafetyFilter:
    """The data filter of ``cfg`` (used when ``use_filter``; as a shadow for random truncation)."""
    return SafetyFilter(cfg.filter_threshold, cfg.filter_beta, cfg.filter_check_all_steps,
                        tuple(cfg.filter_truncate_on_outcomes))


def outcome_cut(cfg: MethodConfig) -> SafetyFilter | None:
    """For a method without the data filter, the cut after outcomes alone (a filter that never
    finds a step unsafe) when ``outcome_cut_without_filter`` asks for it; else ``None``."""
    if cfg.use_filter or not cfg.outcome_cut_without_filter or not cfg.filter_truncate_on_outcomes:
        return None
    return SafetyFilter(-math.inf, cfg.filter_beta, False, tuple(cfg.filter_truncate_on_outcomes))
