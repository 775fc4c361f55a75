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

import numpy as np

from megadagger.experiments.units import Unit, atomic_write_json, resolve_track
from megadagger.scenarios.evaluate import AUTHORS_RULES

__all__ = ["RULES", "RULE_ORDER", "rescore", "rescore_summary", "rescore_table", "rule_kwargs",
           "write_rescore_report"]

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
    "slow-opponent": dict(AUTHORS_RULES),  # = evaluation.rules: authors
    "authors": {**AUTHORS_RULES, "starts": "authors"},  # and their start list
    # not in RULE_ORDER (not re-scored by default): their opponent planner's state across the
    # episodes of their start list (lane 1 in 30 episodes, their slowed episodes)
    "planner-state": {**AUTHORS_RULES, "starts": "authors", "planner_state": "authors"},
}


def rule_kwargs(rule: str) -> dict[str, Any]:
    """``evaluate`` keyword arguments of a rule (``params`` as a ``ScenarioParams``)."""
    from megadagger.scenarios import ScenarioParams

    if rule not in RULES:
        raise ValueError(f"unknown evaluation rule {rule!r}; choose from {list(RULE_ORDER)}")
    kw = dict(RULES[rule])
    kw["params"] = replace(ScenarioParams(), **kw.get("params", {}))
    return kw


def _train_units(results: Path, methods: tuple[str, ...] | None, uids: tuple[str, ...] | None = None) -> list[Path]:
    out = []
    for d in sorted((results / "units").glob("train-*")):
        if not (d / "result.json").is_file() or (uids is not None and d.name not in uids):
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
            pdir = d / "policies" / f"{ck:07d}"
            if not pdir.is_dir():
                raise ValueError(f"{pdir}: checkpoint {ck} of {unit.uid} has no policy; re-make the unit's "
                                 "checkpoints (its results folder's README says how) before re-scoring it")
            policy = MLPPolicy.load(pdir)
            r = evaluate(PolicyController(policy, name=f"{unit.uid} at rollout {ck}"), track,
                         int(ev["rollouts"]), int(ev["seed"]), **kw)
            rows.append({"checkpoint": ck, **{k: v for k, v in r.to_json().items() if k != "collisions"}})
    from megadagger.experiments.provenance import provenance

    atomic_write_json(Path(out_file), {"uid": unit.uid, "method": unit.method, "trial": unit.trial,
                                       "track": unit.track, "rule": rule, "rule_kwargs": RULES[rule],
                                       "checkpoints": rows, "provenance": provenance()})
    return out_file


def rescore(results: str | Path, out: str | Path, rules: tuple[str, ...] = RULE_ORDER, *,
            methods: tuple[str, ...] | None = None, uids: tuple[str, ...] | None = None,
            workers: int = 1) -> list[Path]:
    """Evaluate every checkpoint of the finished training units in ``results`` (optionally only
    ``methods``, or only the units ``uids``) under each of ``rules``; returns the files written or
    already there."""
    results, out = Path(results), Path(out)
    for r in rules:
        rule_kwargs(r)  # an unknown rule fails before any work
    units = _train_units(results, methods, uids)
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


def _per_trial(rows: list[dict[str, Any]], method: str, rule: str, which: str) -> dict[int, float]:
    by_trial: dict[int, list[tuple[int, float]]] = {}
    for r in rows:
        if r["method"] == method and r["rule"] == rule:
            by_trial.setdefault(int(r["trial"]), []).append((int(r["checkpoint"]), float(r["overtake_rate"])))
    out = {}
    for t, cks in by_trial.items():
        cks.sort()
        out[t] = float(np.mean([v for _, v in cks])) if which == "mean" else cks[-1][1]
    return out


def rescore_summary(out: str | Path) -> list[dict[str, Any]]:
    """Per (method, rule): mean over checkpoints and final-checkpoint overtake rates (mean over
    trials, 95% t-interval) and their paired differences against rule ``"paper"`` (trial by trial)."""
    from megadagger.experiments.ablation import paired_difference
    from megadagger.experiments.stats import mean_ci

    rows = rescore_table(out)
    methods = sorted({r["method"] for r in rows}, key=lambda m: (m != "mega-dagger", m))
    summary = []
    for m in methods:
        for rule in [r for r in RULE_ORDER if any(x["rule"] == r and x["method"] == m for x in rows)]:
            entry: dict[str, Any] = {"method": m, "rule": rule}
            for which in ("mean", "final"):
                vals = _per_trial(rows, m, rule, which)
                entry[which], entry[f"{which}_lo"], entry[f"{which}_hi"] = mean_ci(np.array(list(vals.values())))
                entry[f"{which}_trials"] = len(vals)
                d = paired_difference(vals, _per_trial(rows, m, "paper", which))
                entry[f"{which}_diff"], entry[f"{which}_diff_lo"], entry[f"{which}_diff_hi"] = d["mean"], d["lo"], d["hi"]
            summary.append(entry)
    return summary


def write_rescore_report(out: str | Path, title: str = "Re-scored checkpoints") -> Path:
    """``rescore.md``, ``rescore.csv`` (one row per method, trial, checkpoint, rule) and
    ``rescore.png`` (mean curves per method and rule) in ``out``; returns the markdown path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pyarrow as pa
    import pyarrow.csv as pacsv


    out = Path(out)
    rows = rescore_table(out)
    if not rows:
        raise ValueError(f"{out}: no re-scored units")
    tmp = out / ".rescore.csv.tmp"
    pacsv.write_csv(pa.Table.from_pylist(rows), str(tmp))
    tmp.replace(out / "rescore.csv")
    summary = rescore_summary(out)
    cpus = sorted({json.loads(f.read_text())["provenance"].get("cpu_model") or "unrecorded CPU"
                   for f in out.glob("units/*/*.json")})

    def pct(v: float) -> str:
        return "–" if not np.isfinite(v) else f"{100 * v:.1f}%"

    def pts(m: float, lo: float, hi: float) -> str:
        if not np.isfinite(m):
            return ""
        ci = f" [{100 * lo:+.1f}, {100 * hi:+.1f}]" if np.isfinite(lo) else ""
        return f"{100 * m:+.1f}{ci}"

    md = [f"# {title}\n",
          f"Every checkpoint policy evaluated again on 100 episodes under each rule, cumulative in this order: "
          f"{', '.join(f'`{r}`' for r in RULE_ORDER)} (`megadagger.experiments.rescore.RULES`). "
          "Rates are means over trials with 95% t-intervals; differences are paired by trial against `paper` "
          f"(recomputed here, on the same CPU). CPU: {', '.join(cpus)}.\n",
          "| method | rule | trials | mean over checkpoints | final checkpoint | Δ mean vs paper (points) | Δ final vs paper |",
          "|---|---|---|---|---|---|---|"]
    for e in summary:
        md.append(f"| {e['method']} | {e['rule']} | {e['mean_trials']} | {pct(e['mean'])} [{pct(e['mean_lo'])}, "
                  f"{pct(e['mean_hi'])}] | {pct(e['final'])} | "
                  f"{pts(e['mean_diff'], e['mean_diff_lo'], e['mean_diff_hi']) if e['rule'] != 'paper' else ''} | "
                  f"{pts(e['final_diff'], e['final_diff_lo'], e['final_diff_hi']) if e['rule'] != 'paper' else ''} |")
    methods = list(dict.fromkeys(e["method"] for e in summary))
    fig, axes = plt.subplots(1, len(methods), figsize=(4.2 * len(methods), 3.4), squeeze=False, sharey=True)
    for ax, m in zip(axes[0], methods, strict=True):
        for rule in RULE_ORDER:
            pts_ = sorted({r["checkpoint"] for r in rows if r["method"] == m and r["rule"] == rule})
            if not pts_:
                continue
            ys = [np.mean([r["overtake_rate"] for r in rows if r["method"] == m and r["rule"] == rule
                           and r["checkpoint"] == c]) for c in pts_]
            ax.plot(pts_, ys, marker="o", ms=3, label=rule)
        ax.set_title(m)
        ax.set_xlabel("rollouts")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("overtake rate (mean over trials)")
    axes[0][-1].legend(fontsize=7)
    fig.suptitle(f"{title} — {', '.join(cpus)}", fontsize=9)
    fig.tight_layout()
    from megadagger.io.figures import save_figure

    save_figure(fig, out / "rescore.png", dpi=110)
    plt.close(fig)
    md.append("\n![re-scored curves](rescore.png)\n")
    path = out / "rescore.md"
    tmp = out / ".rescore.md.tmp"
    tmp.write_text("\n".join(md) + "\n")
    tmp.replace(path)
    return path
