"""Declarative experiment protocols: one YAML file per result of the paper, validated by pydantic.

A protocol names *what* to run (methods, tracks, trials, a swept parameter, training and
evaluation sizes) at paper scale; ``profiles`` hold dotted-key overrides that scale it down
(``quick``) or change it. :func:`load_protocol` merges a profile and validates the result, so a
bad key or value fails with a field-level message naming the file.

Built-in protocols live in ``megadagger/experiments/protocols/*.yaml``.
"""

from __future__ import annotations

import copy
import math
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from megadagger.experts.lane_switcher import DEFAULT_EXPERT_SEEDS
from megadagger.il.methods import METHODS, MethodConfig, MethodConfigError

__all__ = [
    "AUTHORS_CODE",
    "EXPERIMENT_KINDS",
    "Protocol",
    "ProtocolError",
    "builtin_protocols",
    "load_protocol",
]

#: fidelity "authors-code": where the authors' code differs from the paper's text, as dotted
#: protocol keys and the authors' values (docs/experiments.md cites their code for each)
AUTHORS_CODE: dict[str, Any] = {
    "experts.beside_min_angle": 0.0,  # literal "left or right half of the scan" reversal trigger
    "experts.steer_limit": 0.0,  # unclipped steering labels
    "experts.min_lookahead": 0.5,  # their pure-pursuit lookahead at rest (m)
    "training.end_on_overtake": False,  # training rollouts run on after an overtake
    "training.gate_compares": "intended",  # the gate compares with the un-negated command
    "training.epsilon": 0.9995,  # conflict-resolution similarity threshold
    "training.filter_truncate_on_outcomes": ("collision_wall", "collision_opponent"),
    "training.outcome_cut_without_filter": True,  # that cut in HG-DAgger (and every method) too
    "training.expert_schedule": "blocks",  # 210 rollouts per expert
    "training.episode_seed_period": 210,  # every block replays the same 210 starts
    "training.skip_update_if_nothing_kept": True,  # a rollout left empty by the cut trains nothing
    "evaluation.rules": "authors",
    "source_evaluation.rules": "authors",
}

EXPERIMENT_KINDS = ("filter-study", "method-comparison", "experts-table", "collision-map",
                    "beta-sweep", "epsilon-sweep", "ablation")
METHOD_NAMES = tuple(METHODS)  # the one method list (megadagger.il.methods)
_M = MethodConfig()  # the training fields' defaults are the methods' own


class ProtocolError(ValueError):
    """A protocol file is missing or invalid; the message names the file and the fields."""


def method_field_problem(values: dict[str, Any]) -> str | None:
    """Why :class:`~megadagger.il.MethodConfig` refuses these field values (its message, which
    names the field), or ``None``: the one rule for a method field, wherever it is set."""
    try:
        MethodConfig().with_(**values)
    except MethodConfigError as e:
        # a protocol sets the field under its own name ("epsilon", not "MethodConfig.epsilon")
        return str(e).removeprefix("MethodConfig.")
    return None


def _errors_text(exc: ValidationError) -> str:
    """A validation error's messages, each after its field path (none for a model-level rule)."""
    parts = []
    for e in exc.errors():
        loc = ".".join(str(x) for x in e["loc"])
        msg = str(e["msg"]).removeprefix("Value error, ")
        parts.append(f"{loc}: {msg}" if loc else msg)
    return "; ".join(parts)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ExpertsSpec(_Strict):
    """The imperfect experts: ``count`` lane switchers with P(U) = ``p_undesired``."""

    count: int = Field(5, ge=1, le=len(DEFAULT_EXPERT_SEEDS) * 20)
    p_undesired: float = Field(0.5, ge=0.0, le=1.0)
    seeds: tuple[int, ...] = DEFAULT_EXPERT_SEEDS
    baselines: Literal["single", "all"] = "single"  # which experts BC/DAgger/HG-DAgger* learn from
    min_lookahead: float = Field(0.5, gt=0.0)  # pure-pursuit lookahead at rest (m)
    # lane-switcher fields that tracks may set (megadagger.tracks.settings); left out of unit ids
    # when at their defaults, so results planned before they existed keep their ids
    slowdown_buffer: int = Field(10, ge=0)  # replans of reduced speed after a lane switch
    beside_min_angle: float = Field(math.pi / 2, ge=0.0, le=math.pi)  # rad, see LaneSwitcherParams
    # rad; the lane switcher's commands (labels) are clipped to it; 0: unclipped (the authors')
    steer_limit: float = Field(0.4189, ge=0.0)

    @model_validator(mode="after")
    def _enough_seeds(self) -> ExpertsSpec:
        if len(self.seeds) < self.count:
            raise ValueError(f"experts.seeds has {len(self.seeds)} seeds but experts.count is {self.count}")
        return self


#: TrainingSpec fields that are not MethodConfig fields (the run's sizes and schedule choices)
TRAINING_RUN_FIELDS = ("rollouts", "checkpoint_every", "end_on_overtake", "expert_schedule")


class TrainingSpec(_Strict):
    """Training-run sizes and the method fields a protocol may override (every field but
    ``rollouts``, ``checkpoint_every``, ``end_on_overtake`` and ``expert_schedule`` is the
    :class:`~megadagger.il.MethodConfig` field of the same name, with its default, and is
    validated by ``MethodConfig``'s own rule: the bounds are written once, in
    :mod:`megadagger.il.methods`)."""

    rollouts: int = Field(1000, ge=1)
    checkpoint_every: int = Field(100, ge=1)
    updates_per_round: int = _M.updates_per_round  # 0: no training (as MethodConfig allows)
    train_every: Literal["rollout", "iteration"] = _M.train_every  # the authors: every rollout
    batch_size: int = _M.batch_size
    lr: float = _M.lr
    normalization: Literal["none", "scale", "standardize"] = _M.normalization
    filter_threshold: float = _M.filter_threshold
    filter_beta: int = _M.filter_beta
    epsilon: float = _M.epsilon
    # False: conflict resolution relabels only the new rollout's samples, never stored ones
    # (MethodConfig.relabel_stored; docs/learning.md). Added after results were committed, so it
    # is left out of a unit's id at its default (runner._LATE_DEFAULTS).
    relabel_stored: bool = _M.relabel_stored
    # the resolver's similarity measure and the radius calibration's tolerated mismatch share
    # (MethodConfig.similarity, radius_mismatch; docs/learning.md). Left out of a unit's id at
    # their defaults, like relabel_stored.
    similarity: Literal["cosine", "centred-cosine", "action-radius"] = _M.similarity
    radius_mismatch: float = _M.radius_mismatch
    # the resolver's safety term: sigma at the state (0, the paper) or the smallest sigma over
    # the next k steps of the sample's rollout (MethodConfig.resolver_safety_horizon). Left out
    # of a unit's id at its default, like relabel_stored.
    resolver_safety_horizon: int = _M.resolver_safety_horizon
    # the resolver's winner rule (MethodConfig.resolver_winner); left out of a unit's id at its
    # default, like relabel_stored
    resolver_winner: Literal["omega", "consensus"] = _M.resolver_winner
    # which group members take the winner's label (MethodConfig.resolver_overwrite); left out of
    # a unit's id at its default, like relabel_stored
    resolver_overwrite: Literal["all", "conflicting"] = _M.resolver_overwrite
    # the resolver's score weights (w_safety, w_progress) of omega (MethodConfig.omega_weights);
    # left out of a unit's id at its default, like relabel_stored
    omega_weights: tuple[float, float] = _M.omega_weights
    # the label-quality oracle (MethodConfig.oracle_drop_flagged); left out of a unit's id at its
    # default, like relabel_stored
    oracle_drop_flagged: bool = _M.oracle_drop_flagged
    # the conflict-resolution rule (MethodConfig.resolver_rule): the paper's, or the authors'
    # released rule; left out of a unit's id at its default, like relabel_stored. Not in the
    # authors-code preset, so that the units made before it keep their ids (docs/experiments.md)
    resolver_rule: Literal["paper", "authors"] = _M.resolver_rule
    # what the resolver's similarity compares (MethodConfig.resolver_features): the observations
    # or the novice's last hidden layer; left out of a unit's id at its default, like relabel_stored
    resolver_features: Literal["observation", "novice"] = _M.resolver_features
    # episode outcomes after which the data filter also drops the last beta recorded samples (the
    # authors' code did so after collisions: [collision_wall, collision_opponent]); empty: the
    # paper. Left out of a unit's id at its default, like relabel_stored.
    filter_truncate_on_outcomes: tuple[Literal["overtake", "collision_wall", "collision_opponent", "timeout"], ...] = \
        _M.filter_truncate_on_outcomes
    # the fields below are the authors' code's training protocol (docs/experiments.md, "Fidelity");
    # each is left out of a unit's id at its default (runner._LATE_DEFAULTS)
    outcome_cut_without_filter: bool = _M.outcome_cut_without_filter  # the cut above in every method
    gate_compares: Literal["label", "intended"] = _M.gate_compares  # MethodConfig.gate_compares
    # False: a training rollout does not end at the first overtake, only on contact, the filter's
    # stop or the time limit (the authors' code)
    end_on_overtake: bool = True
    # "method": each method's own schedule; "blocks": the round-robin methods (MEGA-DAgger) take
    # blocks of expert_block rollouts per expert (the authors' code: 210)
    expert_schedule: Literal["method", "blocks"] = "method"
    expert_block: int = _M.expert_block
    episode_seed_period: int = _M.episode_seed_period  # MethodConfig.episode_seed_period
    skip_update_if_nothing_kept: bool = _M.skip_update_if_nothing_kept  # MethodConfig's
    # which expert (0-based) the single-expert methods learn from (MethodConfig.single_expert);
    # the sanity rows train HG-DAgger + filter on each expert alone. Left out of a unit's id at
    # its default, like the fields above
    single_expert: int = Field(_M.single_expert, ge=0)

    @model_validator(mode="after")
    def _method_fields(self) -> TrainingSpec:
        problem = method_field_problem({k: getattr(self, k) for k in type(self).model_fields
                                        if k not in TRAINING_RUN_FIELDS})
        if problem is not None:
            raise ValueError(problem)
        return self



class ArmSpec(_Strict):
    """One arm of an ablation: ``methods`` trained with ``training`` overrides of the protocol's
    ``training`` block (keys: TrainingSpec fields; an empty mapping is the protocol as it is), and
    likewise ``experts`` and ``evaluation`` overrides (applied after the per-track settings and the
    fidelity preset, so an arm can switch one of them alone)."""

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._+-]*$", max_length=40)
    methods: tuple[str, ...] = Field(min_length=1)
    training: dict[str, Any] = Field(default_factory=dict)
    experts: dict[str, Any] = Field(default_factory=dict)
    evaluation: dict[str, Any] = Field(default_factory=dict)
    description: str = ""

    @field_validator("methods")
    @classmethod
    def _known(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        bad = [m for m in v if m not in METHOD_NAMES]
        if bad:
            raise ValueError(f"unknown method(s) {bad}; choose from {list(METHOD_NAMES)}")
        if len(set(v)) != len(v):
            raise ValueError(f"methods has duplicates: {list(v)}")
        return v

    @field_validator("training", "experts", "evaluation")
    @classmethod
    def _known_fields(cls, v: dict[str, Any], info: ValidationInfo) -> dict[str, Any]:
        model = {"training": TrainingSpec, "experts": ExpertsSpec, "evaluation": EvaluationSpec}[info.field_name]
        bad = sorted(k for k in v if k not in model.model_fields)
        if bad:
            raise ValueError(f"unknown {info.field_name} field(s) {bad}; choose from {sorted(model.model_fields)}")
        return v


class EvaluationSpec(_Strict):
    rollouts: int = Field(100, ge=1)
    seed: int = Field(0, ge=0)  # numpy seeds are >= 0; trial t of experts-table uses seed + t
    # how the experts-table / collision-map evaluations count outcomes: "ours" (the paper's text),
    # or also "authors" (their scripts: wall-only collisions, overtakes do not end episodes, rates
    # clipped); "both" records both countings (scenarios.evaluate's ``counting``)
    counting: Literal["ours", "both"] = "ours"
    # "paper": the paper's text (scenarios.evaluate); "authors": their scripts' rules
    # (scenarios.evaluate.AUTHORS_RULES: episodes end only on contact or at 8 s, their counting,
    # the opponent-LiDAR overtake test, iTTC wall contact, a slowed opponent in the first 9 episodes)
    rules: Literal["paper", "authors"] = "paper"


# the swept parameter each sweep kind must use, and the values each parameter may take
SWEPT_PARAMETER = {"filter-study": "p_undesired", "beta-sweep": "filter_beta", "epsilon-sweep": "epsilon"}


class ParameterSpec(_Strict):
    """A swept parameter: a training/expert field and its values."""

    name: Literal["p_undesired", "filter_beta", "epsilon"]
    values: tuple[float, ...] = Field(min_length=1)

    @model_validator(mode="after")
    def _values_in_range(self) -> ParameterSpec:
        for v in self.values:
            if self.name == "p_undesired" and not 0.0 <= v <= 1.0:
                raise ValueError(f"p_undesired value {v:g} is outside [0, 1]")
            if self.name in ("epsilon", "filter_beta"):  # method fields: MethodConfig's rule
                problem = method_field_problem(
                    {self.name: int(v) if self.name == "filter_beta" and v == int(v) else v})
                if problem is not None:
                    raise ValueError(f"{self.name} value {v:g}: {problem}")
        if len(set(self.values)) != len(self.values):
            raise ValueError(f"parameter.values has duplicates: {list(self.values)}")
        return self


class Protocol(_Strict):
    """One experiment of the paper (see ``EXPERIMENT_KINDS``)."""

    name: str
    kind: Literal["filter-study", "method-comparison", "experts-table", "collision-map",
                  "beta-sweep", "epsilon-sweep", "ablation"]
    description: str = ""
    paper_reference: str = ""
    tracks: tuple[str, ...] = ("default",)
    methods: tuple[str, ...] = ()
    trials: int = Field(5, ge=1)
    seed: int = Field(0, ge=0)  # trial t trains with seed + t
    experts: ExpertsSpec = ExpertsSpec()
    training: TrainingSpec = TrainingSpec()
    evaluation: EvaluationSpec = EvaluationSpec()
    parameter: ParameterSpec | None = None
    source_method: str = "mega-dagger"  # experts-table / collision-map: the learned policy shown
    # checkpoint evaluation of that policy's training runs; the defaults equal method-comparison's,
    # so the same training runs are shared (computed once) between the experiments
    source_evaluation: EvaluationSpec = EvaluationSpec()
    # ablation: the arms, the arm every other is paired with (same method, same trial seed), and
    # a results directory whose finished units are reused for units planned identically (relative
    # paths: from the working directory; absent directory: the units are computed)
    arms: tuple[ArmSpec, ...] = ()
    baseline_arm: str = "baseline"
    baseline_from: str | None = None
    # per-track values, {track name or path as given: {dotted key: value or {value, reason}}}; they
    # override the known-track registry and a settings file beside the track (tracks.settings)
    track_settings: dict[str, dict[str, Any]] = Field(default_factory=dict)
    # "paper": the paper's text; "authors-code": every setting of AUTHORS_CODE, applied after the
    # per-track settings (runner.protocol_for_track), so arms and swept parameters still win
    fidelity: Literal["paper", "authors-code"] = "paper"
    profile: str = "paper"

    def arm_training(self, arm: ArmSpec) -> TrainingSpec:
        """The protocol's training block with ``arm``'s overrides applied (validated)."""
        return TrainingSpec.model_validate({**self.training.model_dump(), **arm.training})

    def arm_protocol(self, arm: ArmSpec) -> Protocol:
        """The protocol with ``arm``'s experts and evaluation overrides applied (validated)."""
        if not arm.experts and not arm.evaluation:
            return self
        return self.model_copy(update={
            "experts": ExpertsSpec.model_validate({**self.experts.model_dump(), **arm.experts}),
            "evaluation": EvaluationSpec.model_validate({**self.evaluation.model_dump(), **arm.evaluation})})

    @field_validator("methods", "source_method")
    @classmethod
    def _known_methods(cls, v: tuple[str, ...] | str) -> tuple[str, ...] | str:
        bad = [m for m in ((v,) if isinstance(v, str) else v) if m not in METHOD_NAMES]
        if bad:
            raise ValueError(f"unknown method(s) {bad}; choose from {list(METHOD_NAMES)}")
        return v

    @classmethod
    def from_manifest(cls, data: dict[str, Any]) -> Protocol:
        """A protocol saved in a results directory's ``manifest.json``.

        Checks added after the directory was written are not applied: its units were planned
        from exactly this protocol, and re-reading it must not fail.
        """
        return cls.model_validate(data, context={"from_manifest": True})

    @model_validator(mode="after")
    def _consistent(self, info: ValidationInfo) -> Protocol:
        needs_param = self.kind in ("filter-study", "beta-sweep", "epsilon-sweep")
        if needs_param and self.parameter is None:
            raise ValueError(f"kind {self.kind!r} needs a 'parameter' block")
        if self.kind in ("filter-study", "method-comparison", "beta-sweep", "epsilon-sweep") and not self.methods:
            raise ValueError(f"kind {self.kind!r} needs at least one entry in 'methods'")
        if self.training.checkpoint_every > self.training.rollouts:
            raise ValueError("training.checkpoint_every must be <= training.rollouts")
        if self.training.single_expert >= self.experts.count:
            raise ValueError(f"training.single_expert is {self.training.single_expert}, but there are "
                             f"only {self.experts.count} experts (0-based: 0 .. {self.experts.count - 1})")
        if needs_param and self.parameter is not None and self.parameter.name != SWEPT_PARAMETER[self.kind]:
            raise ValueError(f"kind {self.kind!r} sweeps parameter {SWEPT_PARAMETER[self.kind]!r}, "
                             f"not {self.parameter.name!r}")
        if self.kind == "ablation":
            self._check_arms()
        elif self.arms:
            raise ValueError(f"'arms' is only for kind 'ablation', not {self.kind!r}")
        saved = bool(info.context and info.context.get("from_manifest"))
        if self.kind in ("experts-table", "collision-map") and not saved:
            # the best checkpoint is picked on source_evaluation's episodes; scoring it on the same
            # episodes again would report the maximum of noisy estimates, not a fresh measurement
            used = {self.evaluation.seed + t for t in range(self.trials)}
            if self.source_evaluation.seed in used:
                raise ValueError(
                    f"evaluation.seed ({self.evaluation.seed}, +trial) must not reuse source_evaluation.seed "
                    f"({self.source_evaluation.seed}): the policy would be scored on the episodes its "
                    "checkpoint was selected on")
        return self


    def _check_arms(self) -> None:
        if not self.arms:
            raise ValueError("kind 'ablation' needs at least one entry in 'arms'")
        names = [a.name for a in self.arms]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"arms: duplicate arm name(s) {dup}")
        if self.baseline_arm not in names:
            raise ValueError(f"baseline_arm {self.baseline_arm!r} is not one of the arms {names}")
        seen: dict[tuple[str, str], str] = {}
        for i, arm in enumerate(self.arms):
            try:
                tr = self.arm_training(arm)
            except ValidationError as exc:
                raise ValueError(f"arms.{i} ({arm.name}).training: {_errors_text(exc)}") from None
            for block, model in (("experts", ExpertsSpec), ("evaluation", EvaluationSpec)):
                try:
                    model.model_validate({**getattr(self, block).model_dump(), **getattr(arm, block)})
                except ValidationError as exc:
                    raise ValueError(f"arms.{i} ({arm.name}).{block}: {_errors_text(exc)}") from None
            if tr.checkpoint_every > tr.rollouts:
                raise ValueError(f"arms.{i} ({arm.name}).training: checkpoint_every must be <= rollouts")
            pa = self.arm_protocol(arm)
            if tr.single_expert >= pa.experts.count:
                raise ValueError(f"arms.{i} ({arm.name}).training: single_expert is {tr.single_expert}, "
                                 f"but there are only {pa.experts.count} experts (0-based)")
            # an override of a key that tracks may set (tracks.settings.SETTING_KEYS) counts even at
            # the project default: a per-track value applied later makes it differ from the baseline
            from megadagger.tracks.settings import SETTING_KEYS

            per_track = sorted(f"{b}.{k}" for b, d in (("training", arm.training), ("experts", arm.experts))
                               for k in d if f"{b}.{k}" in SETTING_KEYS)
            for m in arm.methods:
                key = (m, tr.model_dump_json(), pa.experts.model_dump_json(), pa.evaluation.model_dump_json(),
                       tuple(per_track))
                if key in seen:
                    raise ValueError(f"arms {seen[key]!r} and {arm.name!r} train {m} with the same settings "
                                     "(they would be the same runs)")
                seen[key] = arm.name


def _set_dotted(d: dict[str, Any], key: str, value: Any, source: str) -> None:
    parts = str(key).split(".")
    cur = d
    for p in parts[:-1]:
        if not isinstance(cur.get(p, {}), dict):
            raise ProtocolError(f"{source}: override {key!r}: {p!r} is not a mapping")
        cur = cur.setdefault(p, {})
    cur[parts[-1]] = value


def _format_validation(source: str, err: ValidationError) -> str:
    lines = [f"{source}: invalid protocol"]
    for e in err.errors():
        loc = ".".join(str(x) for x in e["loc"]) or "(top level)"
        lines.append(f"  {loc}: {e['msg']}")
    return "\n".join(lines)


def parse_protocol(raw: dict[str, Any], source: str, profile: str = "paper",
                   overrides: dict[str, Any] | None = None) -> Protocol:
    """Validate a raw protocol mapping with a profile and extra dotted overrides applied."""
    if not isinstance(raw, dict):
        raise ProtocolError(f"{source}: a protocol must be a mapping")
    data = copy.deepcopy(raw)
    profiles = data.pop("profiles", {}) or {}
    if not isinstance(profiles, dict):
        raise ProtocolError(f"{source}: 'profiles' must be a mapping of profile name -> overrides")
    if profile != "paper":
        if profile not in profiles:
            raise ProtocolError(f"{source}: no profile {profile!r} (has: paper, {', '.join(profiles)})")
        entries = profiles[profile] or {}
        if not isinstance(entries, dict):
            raise ProtocolError(f"{source}: profile {profile!r} must be a mapping of dotted keys -> values")
        for k, v in entries.items():
            _set_dotted(data, k, v, f"{source}, profile {profile}")
    for k, v in (overrides or {}).items():
        _set_dotted(data, k, v, source)
    data["profile"] = profile
    try:
        return Protocol.model_validate(data)
    except ValidationError as exc:
        raise ProtocolError(_format_validation(source, exc)) from None


def _builtin_dir():
    return resources.files("megadagger.experiments") / "protocols"


def builtin_protocols() -> list[str]:
    """Names of the packaged protocols: the paper's results in its order, then the others by name."""
    names = [p.name[:-5] for p in _builtin_dir().iterdir() if p.name.endswith(".yaml")]
    return sorted(names, key=lambda n: (EXPERIMENT_KINDS.index(n) if n in EXPERIMENT_KINDS else 99, n))


def load_protocol(name_or_path: str | Path, profile: str = "paper",
                  overrides: dict[str, Any] | None = None) -> Protocol:
    """A packaged protocol by name, or a YAML file, with ``profile`` applied."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml"):
        if not p.is_file():
            raise ProtocolError(f"{p}: protocol file not found")
        text, source = p.read_text(), str(p)
    else:
        f = _builtin_dir() / f"{name_or_path}.yaml"
        if not f.is_file():
            raise ProtocolError(f"unknown experiment {name_or_path!r}; built-in: {', '.join(builtin_protocols())}")
        text, source = f.read_text(), f"protocol {name_or_path}"
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        raise ProtocolError(f"{source}: does not parse as YAML ({where}"
                            f"{getattr(exc, 'problem', None) or exc}); expected a protocol "
                            "mapping (see docs/experiments.md)") from None
    return parse_protocol(raw, source, profile, overrides)
