"""Re-score a results directory's training checkpoints under other evaluation rules, without training.

Every training unit of a results directory keeps each checkpoint's policy
(``units/<id>/policies/<rollout>``). :func:`rescore` evaluates those policies again under named
evaluation rules (:data:`RULES`: the paper's text, the authors' scripts, and the steps between
them, cumulative in a fixed order) and writes one JSON file per (unit, rule) under
``<out>/units/<id>/<rule>.json``, atomically, so an interrupted re-score continues where it stopped.
:func:`rescore_table` reads them back as one row per (method, trial, checkpoint, rule).

The rules are :func:`megadagger.scenarios.evaluate` keyword arguments; ``"paper"`` re-computes the
committed evaluation on this machine, so every comparison is between numbers made on one CPU.
"""

from __future__ import annotations

import json
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

from megadagger.experiments.units import Unit, atomic_write_json, resolve_track

__all__ = ["RULES", "RULE_ORDER", "rescore", "rescore_table", "rule_kwargs"]

#: each rule adds one of the authors' evaluation rules to the one before it
#: (scenarios.evaluate's module docs; docs/experiments.md cites their code)
RULE_ORDER = ("paper", "contact-ends", "lidar-overtake", "ittc-walls", "slow-opponent", "authors")
RULES: dict[str, dict[str, Any]] = {
    "paper": {},
    # episodes end only on contact or at 8 s; an overtake counts if it held at any step; only
    # wall contacts count as collisions, clipped to 1 - overtakes
    "contact-ends": {"counting": "authors"},
    "lidar-overtake": {"counting": "authors", "params": {"overtake_rule": "opponent_lidar"}},
    "ittc-walls": {"counting": "authors", "params": {"overtake_rule": "opponent_lidar",
                                                     "collision_model": "ittc"}},
    "slow-opponent": {"counting": "authors", "opponent_slow_episodes": 9,
                      "params": {"overtake_rule": "opponent_lidar", "collision_model": "ittc"}},
    "authors": {"counting": "authors", "opponent_slow_episodes": 9, "starts": "authors",
                "params": {"overtake_rule": "opponent_lidar", "collision_model": "ittc"}},
}


def rule_kwargs(rule: str) -> dict[str, Any]:
    """``evaluate`` keyword arguments of a rule (``params`` as a ``ScenarioParams``)."""
    from megadagger.scenarios import ScenarioParams

    if rule not in RULES:
        raise ValueError(f"unknown evaluation rule {rule!r}; choose from {list(RULE_ORDER)}")
    kw = dict(RULES[rule])
    kw["params"] = replace(ScenarioParams(), **kw.get("params", {}))
    return kw


def _train_units(results: Path, methods: tuple[str, ...] | None) -> list[Path]:
    out = []
    for d in sorted((results / "units").glob("train-*")):
        if not (d / "result.json").is_file():
            continue
        unit = Unit.from_json(json.loads((d / "unit.json").read_text()))
        if methods is None or unit.method in methods:
            out.append(d)
    return out


def _rescore_one(unit_dir: str, rule: str, out_file: str) -> str:
    from megadagger.experiments.units import _single_thread
    from megadagger.il import MLPPolicy
    from megadagger.scenarios import PolicyController, evaluate

    d = Path(unit_dir)
    result = json.loads((d / "result.json").read_text())
    unit = Unit.from_json(result["unit"])
    ev = unit.spec["evaluation"]
    track = resolve_track(unit.track)
    kw = rule_kwargs(rule)
    rows = []
    with _single_thread():
        for ck in sorted(int(c["checkpoint"]) for c in result["checkpoints"]):
            policy = MLPPolicy.load(d / "policies" / f"{ck:07d}")
            r = evaluate(PolicyController(policy, name=f"{unit.uid} at rollout {ck}"), track,
                         int(ev["rollouts"]), int(ev["seed"]), **kw)
            rows.append({"checkpoint": ck, **{k: v for k, v in r.to_json().items() if k != "collisions"}})
    from megadagger.experiments.provenance import provenance

    atomic_write_json(Path(out_file), {"uid": unit.uid, "method": unit.method, "trial": unit.trial,
                                       "track": unit.track, "rule": rule, "rule_kwargs": RULES[rule],
                                       "checkpoints": rows, "provenance": provenance()})
    return out_file


def rescore(results: str | Path, out: str | Path, rules: tuple[str, ...] = RULE_ORDER, *,
            methods: tuple[str, ...] | None = None, workers: int = 1) -> list[Path]:
    """Evaluate every checkpoint of the finished training units in ``results`` (optionally only
    ``methods``) under each of ``rules``; returns the files written or already there."""
    results, out = Path(results), Path(out)
    for r in rules:
        rule_kwargs(r)  # an unknown rule fails before any work
    units = _train_units(results, methods)
    if not units:
        raise ValueError(f"{results}: no finished training units to re-score")
    jobs = []
    for rule in rules:  # rule-major: the first rules finish for every unit first
        for d in units:
            f = out / "units" / d.name / f"{rule}.json"
            if not f.is_file():
                jobs.append((str(d), rule, str(f)))
    if workers <= 1:
        for j in jobs:
            _rescore_one(*j)
    else:
        with ProcessPoolExecutor(workers) as pool:
            list(pool.map(_rescore_one, *zip(*jobs, strict=True)) if jobs else ())
    return [out / "units" / d.name / f"{rule}.json" for rule in rules for d in units]


def rescore_table(out: str | Path) -> list[dict[str, Any]]:
    """One row per (method, trial, checkpoint, rule) of a re-score directory: the rates."""
    rows = []
    for f in sorted(Path(out).glob("units/*/*.json")):
        d = json.loads(f.read_text())
        for c in d["checkpoints"]:
            rows.append({"method": d["method"], "trial": d["trial"], "track": d["track"], "rule": d["rule"],
                         "checkpoint": c["checkpoint"], "overtake_rate": c["overtake_rate"],
                         "collision_rate": c["collision_rate"], "unit": d["uid"]})
    return rows
