"""Units of work: one training run, one expert evaluation, or one evaluation of a trained policy.

A unit is a small frozen description (JSON-able) whose id is a hash of everything that affects its
numbers, so the same run requested by two experiments is computed once. :func:`run_unit` executes
a unit inside ``<out>/units/<id>/`` and writes ``result.json`` atomically when it is finished;
a training unit also checkpoints as it goes (via :func:`megadagger.il.run_training`) and writes
each checkpoint's evaluation atomically, so a killed unit resumes where it stopped and gives the
same numbers as an uninterrupted run.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from megadagger.jsonable import json_default

__all__ = ["Unit", "atomic_write_json", "dataset_summary", "rollout_outcomes", "run_unit", "unit_dir"]


@dataclass(frozen=True)
class Unit:
    """One unit of work.

    ``kind``: ``"train"`` (train ``method`` and evaluate every checkpoint), ``"expert"`` (evaluate
    expert ``expert_index``) or ``"policy"`` (evaluate the best checkpoint of training unit
    ``source``). ``spec`` holds the resolved settings (experts, training, evaluation, parameter).
    """

    kind: str
    track: str
    method: str = ""
    trial: int = 0
    seed: int = 0
    expert_index: int = -1
    parameter: str = ""
    parameter_value: float = float("nan")
    source: str = ""
    spec: dict[str, Any] = field(default_factory=dict)

    @property
    def uid(self) -> str:
        d = asdict(self)
        d["parameter_value"] = None if np.isnan(self.parameter_value) else self.parameter_value
        blob = json.dumps(d, sort_keys=True, default=str).encode()
        label = f"{self.kind}-{self.method or ('expert' + str(self.expert_index))}-t{self.trial}"
        return f"{label}-{hashlib.sha256(blob).hexdigest()[:12]}"

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["parameter_value"] = None if np.isnan(self.parameter_value) else self.parameter_value
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Unit:
        d = dict(d)
        d["parameter_value"] = float("nan") if d.get("parameter_value") is None else d["parameter_value"]
        return cls(**d)


def unit_dir(out: Path, uid: str) -> Path:
    return Path(out) / "units" / uid


def atomic_write_json(path: Path, obj: Any) -> None:
    """Write JSON to ``path`` atomically (temporary file in the same folder, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=json_default))
    os.replace(tmp, path)


# ------------------------------------------------------------------------------------------
def resolve_track(name: str):
    from megadagger.tracks import DEFAULT_TRACK, load_track

    return load_track(DEFAULT_TRACK if name == "default" else name)


# experts-spec fields absent from units planned before they existed (their defaults)
EXPERT_FIELD_DEFAULTS: dict[str, Any] = {"slowdown_buffer": 10, "beside_min_angle": 1.5707963267948966,
                                         "steer_limit": 0.4189}


def expert_params(ex: dict[str, Any]) -> dict[str, Any]:
    """``make_expert`` keyword arguments of an experts spec (pure pursuit and lane-switcher fields)."""
    from megadagger.experts import PurePursuitParams

    kw: dict[str, Any] = {"pure_pursuit": PurePursuitParams(min_l=ex["min_lookahead"])}
    kw["slowdown_buffer"] = int(ex.get("slowdown_buffer", EXPERT_FIELD_DEFAULTS["slowdown_buffer"]))
    kw["beside_min_angle"] = float(ex.get("beside_min_angle", EXPERT_FIELD_DEFAULTS["beside_min_angle"]))
    kw["steer_limit"] = float(ex.get("steer_limit", EXPERT_FIELD_DEFAULTS["steer_limit"]))
    return kw


def evaluation_kwargs(ev: dict[str, Any]) -> dict[str, Any]:
    """``evaluate`` keyword arguments of an evaluation spec's ``rules`` (absent: the paper's)."""
    from dataclasses import replace

    from megadagger.scenarios import ScenarioParams
    from megadagger.scenarios.evaluate import AUTHORS_RULES

    if ev.get("rules", "paper") == "paper":
        return {}
    kw = {k: v for k, v in AUTHORS_RULES.items() if k != "params"}
    # their counting needs episodes that run on after an overtake
    kw["params"] = replace(ScenarioParams(), end_on_overtake=False, **AUTHORS_RULES["params"])
    return kw


def _task(unit: Unit, track):
    from megadagger.scenarios import ScenarioParams
    from megadagger.scenarios.task import RacingTask

    ex = unit.spec["experts"]
    p_u = unit.parameter_value if unit.parameter == "p_undesired" else ex["p_undesired"]
    seeds = tuple(ex["seeds"][: ex["count"]])
    params = ScenarioParams(end_on_overtake=bool(unit.spec["training"].get("end_on_overtake", True)))
    return RacingTask(track, float(p_u), seeds, params=params, **expert_params(ex))


def _method_config(unit: Unit):
    """``METHODS[unit.method]`` with the protocol's training fields (the one method definition;
    the protocol only overrides named fields), resolved for the unit's rollout count and for the
    racing task as ``run_training`` resolves it (its gate thresholds:
    ``RacingTask.gate_thresholds``), so results record the values used."""
    from megadagger.il import method_config, prepare_method
    from megadagger.scenarios.task import RacingTask

    tr = unit.spec["training"]
    # every TrainingSpec field but the run's sizes is the MethodConfig field of the same name; a
    # unit planned before a field existed lacks it and gets the method's default
    kw: dict[str, Any] = {k: tr[k] for k in _training_fields() if k in tr}
    if unit.spec["experts"]["baselines"] == "all":  # the single-expert baselines learn from all
        kw["experts"] = "round_robin"
    if tr.get("expert_schedule", "method") == "blocks" and \
            kw.get("experts", method_config(unit.method).experts) == "round_robin":
        kw["experts"] = "blocks"
    if unit.parameter in ("filter_beta", "epsilon"):
        kw[unit.parameter] = int(unit.parameter_value) if unit.parameter == "filter_beta" else float(unit.parameter_value)
    return prepare_method(unit.method, kw, task=RacingTask, rollouts=tr["rollouts"])


def _training_fields() -> tuple[str, ...]:
    """The TrainingSpec fields that are MethodConfig fields of the same name."""
    from megadagger.experiments.protocol import TRAINING_RUN_FIELDS, TrainingSpec

    return tuple(k for k in TrainingSpec.model_fields if k not in TRAINING_RUN_FIELDS)


def dataset_summary(ds) -> dict[str, Any]:
    """Sample counts of a training run's dataset: ``collected``, ``kept``, ``replaced`` (by conflict
    resolution), ``status_<name>`` per :class:`~megadagger.il.dataset.Status`, ``removed`` and
    ``removal_ratio`` (NaN without samples)."""
    from megadagger.il.dataset import Relabel, Status

    status = ds.column("status")
    relabel = ds.column("relabel")
    out = {"collected": int(len(ds)), "kept": int((status == Status.KEPT).sum()),
           "replaced": int((relabel == Relabel.CONFLICT).sum())}
    for s in Status:
        n = int((status == s).sum())
        if s is Status.ORACLE_DROPPED and not n:
            continue  # added later: absent while unused, so earlier results keep their files
        out[f"status_{s.name.lower()}"] = n
    out["removed"] = out["collected"] - out["kept"]
    out["removal_ratio"] = out["removed"] / out["collected"] if out["collected"] else float("nan")
    return out


def rollout_outcomes(ds) -> dict[str, int]:
    """How many of the dataset's rollouts (its rollout records) ended with each outcome."""
    outcomes: dict[str, int] = {}
    for r in ds.rollouts:
        outcomes[str(r.get("outcome"))] = outcomes.get(str(r.get("outcome")), 0) + 1
    return outcomes


def _run_train(unit: Unit, d: Path) -> dict[str, Any]:
    from megadagger.experiments.training_run import TrainingRun
    from megadagger.il import check_resumable, run_training
    from megadagger.scenarios import OvertakingScenario, PolicyController, evaluate

    track = resolve_track(unit.track)
    task = _task(unit, track)
    cfg = _method_config(unit)
    tr, ev = unit.spec["training"], unit.spec["evaluation"]
    n_eval, eval_seed = int(ev["rollouts"]), int(ev["seed"])
    ev_kw = evaluation_kwargs(ev)
    scenario = OvertakingScenario(track, n_eval, ev_kw.pop("params", None), seed=eval_seed)
    evals_dir, pol_dir = d / "evals", d / "policies"
    # datasets can be large: keep the two newest checkpoints (a resume falls back to the older
    # one if the newest is found broken)
    run = TrainingRun(d, keep_checkpoints=2)
    run.begin({"unit": unit.uid, "method_config": cfg.to_json()}, resume=True,
              check=lambda ck: check_resumable(ck, cfg, unit.seed, tr["rollouts"]))

    def on_rollout(n: int, policy, record: dict[str, Any]) -> None:
        if n % tr["checkpoint_every"] != 0 and n != tr["rollouts"]:
            return
        f = evals_dir / f"{n:07d}.json"
        if not f.exists():
            r = evaluate(PolicyController(policy, name=f"{unit.uid} at rollout {n}"), track, n_eval,
                         eval_seed, scenario=scenario, **ev_kw)
            policy.save(pol_dir / f"{n:07d}")
            atomic_write_json(f, {"checkpoint": n, **r.to_json()})

    with run.logging(on_rollout) as callback:
        res = run_training(task, cfg, tr["rollouts"], seed=unit.seed,
                           checkpoint_dir=run.checkpoint_dir,
                           checkpoint_every=tr["checkpoint_every"], resume=True, callback=callback)
    evals = [json.loads(p.read_text()) for p in sorted(evals_dir.glob("*.json"))]
    outcomes = [h.get("outcome") for h in res.history]
    train_outcomes = {o: outcomes.count(o) for o in sorted({str(x) for x in outcomes})}
    return {"checkpoints": evals, "dataset": dataset_summary(res.dataset),
            "training_outcomes": train_outcomes, "method_config": cfg.to_json()}


def _run_expert(unit: Unit, d: Path) -> dict[str, Any]:
    from megadagger.scenarios import ExpertController, make_expert

    track = resolve_track(unit.track)
    ex, ev = unit.spec["experts"], unit.spec["evaluation"]
    expert = make_expert(track, float(ex["p_undesired"]), int(ex["seeds"][unit.expert_index]),
                         **expert_params(ex))
    return _evaluations(ExpertController(expert), track, ev)


def _evaluations(controller, track, ev: dict[str, Any]) -> dict[str, Any]:
    """``evaluation`` (our counting) and, with ``counting: both``, ``evaluation_authors``."""
    from megadagger.scenarios import evaluate

    n, seed = int(ev["rollouts"]), int(ev["seed"])
    out = {"evaluation": evaluate(controller, track, n, seed, **evaluation_kwargs(ev)).to_json()}
    if ev.get("counting", "ours") == "both" and ev.get("rules", "paper") == "paper":
        out["evaluation_authors"] = evaluate(controller, track, n, seed, counting="authors").to_json()
    return out


def best_checkpoint(evals: list[dict[str, Any]]) -> dict[str, Any]:
    """The checkpoint with the highest overtake rate (ties: lower collision rate, then earlier)."""
    return sorted(evals, key=lambda e: (-e["overtake_rate"], e["collision_rate"], e["checkpoint"]))[0]


def _run_policy(unit: Unit, d: Path, out: Path) -> dict[str, Any]:
    from megadagger.il import MLPPolicy
    from megadagger.scenarios import PolicyController

    src = unit_dir(out, unit.source)
    result = json.loads((src / "result.json").read_text())
    best = best_checkpoint(result["checkpoints"])
    policy = MLPPolicy.load(src / "policies" / f"{best['checkpoint']:07d}")
    track = resolve_track(unit.track)
    return {**_evaluations(PolicyController(policy, name=f"{unit.source} at rollout {best['checkpoint']}"),
                           track, unit.spec["evaluation"]),
            "checkpoint": best["checkpoint"]}


def run_unit(unit_json: dict[str, Any], out: str) -> dict[str, Any]:
    """Execute a unit (unless its ``result.json`` exists) and return its result.

    The unit runs with one torch and one numba thread (workers are the unit of parallelism); the
    caller's thread settings are restored afterwards.
    """
    with _single_thread():
        return _run_unit(unit_json, out)


def _run_unit(unit_json: dict[str, Any], out: str) -> dict[str, Any]:
    unit = Unit.from_json(unit_json)
    out_p = Path(out)
    d = unit_dir(out_p, unit.uid)
    final = d / "result.json"
    if final.exists():
        return json.loads(final.read_text())
    d.mkdir(parents=True, exist_ok=True)
    atomic_write_json(d / "unit.json", unit.to_json())
    t0 = time.time()
    if unit.kind == "train":
        body = _run_train(unit, d)
    elif unit.kind == "expert":
        body = _run_expert(unit, d)
    elif unit.kind == "policy":
        body = _run_policy(unit, d, out_p)
    else:
        raise ValueError(f"unknown unit kind {unit.kind!r}")
    from megadagger.experiments.provenance import provenance

    result = {"uid": unit.uid, "unit": unit.to_json(), **body, "wall_time_s": time.time() - t0,
              "finished": time.strftime("%Y-%m-%dT%H:%M:%S"), "provenance": provenance()}
    atomic_write_json(final, result)
    if unit.kind == "train":
        from megadagger.experiments.training_run import TrainingRun

        TrainingRun(d).drop_checkpoints()  # the run's results are final
    return result


@contextmanager
def _single_thread():
    """One torch, numba and BLAS thread inside the block, so a unit's numbers do not depend on
    where it runs (in-process, a pool worker or a Ray task). Pool workers also pin BLAS through
    the environment before any library starts its threads."""
    import numba
    import torch
    from threadpoolctl import threadpool_limits

    before = (torch.get_num_threads(), numba.get_num_threads())
    torch.set_num_threads(1)
    numba.set_num_threads(1)
    try:
        with threadpool_limits(limits=1):
            yield
    finally:
        torch.set_num_threads(before[0])
        numba.set_num_threads(before[1])
