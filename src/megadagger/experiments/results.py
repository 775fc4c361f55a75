"""The results store: one tidy table of numbers, a table of runs, a table of collision points.

* ``results.parquet`` / ``results.csv``: a row per (experiment, method, track, trial, checkpoint,
  parameter, parameter_value, metric, value). Expert rows have method ``expert-<k>`` and
  checkpoint 0; the learned policy of Table III / Fig. 7 has its best checkpoint. With
  ``evaluation.counting: both`` those rows also carry ``<rate>_authors`` metrics: the same
  evaluation counted the authors' way (``scenarios.evaluate``).
* ``runs.parquet`` / ``runs.csv``: a row per unit of work with its resolved config, seed, git
  commit, package versions and wall time.
* ``collisions.parquet`` / ``.csv``: where the ego collided in each evaluation of the
  experts-table and collision-map experiments (x, y, kind).
* ``training.parquet`` / ``.csv``: a row per training rollout of every learning curve (from each
  unit's ``log.jsonl``): its outcome, its length, how many of its steps the expert drove, how many samples were
  kept, the training-set size after it, how many stored labels conflict resolution rewrote and
  the mean minibatch loss of the update that followed.

Files are written atomically (temporary file, then rename).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from megadagger.experiments.rolloutlog import read_rollout_log
from megadagger.experiments.stats import rate_ci
from megadagger.experiments.units import unit_dir

__all__ = ["RATE_METRICS", "collect_results", "headline_table", "load_results", "training_log"]

RATE_METRICS = ("overtake_rate", "collision_rate", "collision_wall_rate", "collision_opponent_rate",
                "timeout_rate")
AUTHORS_SUFFIX = "_authors"  # e.g. overtake_rate_authors: the authors' counting (evaluate(counting=...))
EXTRA_METRICS = ("mean_progress_m", "mean_time_to_overtake_s", "n")
DATASET_METRICS = ("collected", "kept", "removed", "replaced", "removal_ratio")


def _write_table(rows: list[dict[str, Any]], path_stem: Path, schema: pa.Schema) -> None:
    table = pa.Table.from_pylist(rows, schema=schema)
    for suffix, writer in ((".parquet", lambda t, p: pq.write_table(t, p)),
                           (".csv", lambda t, p: pacsv.write_csv(t, p))):
        final = path_stem.with_suffix(suffix)
        tmp = final.with_name(f".{final.name}.{os.getpid()}.tmp")
        writer(table, str(tmp))
        os.replace(tmp, final)


RESULTS_SCHEMA = pa.schema([
    ("experiment", pa.string()), ("method", pa.string()), ("track", pa.string()),
    ("trial", pa.int32()), ("checkpoint", pa.int32()), ("parameter", pa.string()),
    ("parameter_value", pa.float64()), ("metric", pa.string()), ("value", pa.float64()),
])
RUNS_SCHEMA = pa.schema([
    ("uid", pa.string()), ("kind", pa.string()), ("experiments", pa.string()),
    ("method", pa.string()), ("track", pa.string()), ("trial", pa.int32()), ("seed", pa.int64()),
    ("parameter", pa.string()), ("parameter_value", pa.float64()), ("config", pa.string()),
    ("git_commit", pa.string()), ("versions", pa.string()), ("wall_time_s", pa.float64()),
    ("finished", pa.string()),
])
COLLISIONS_SCHEMA = pa.schema([
    ("experiment", pa.string()), ("method", pa.string()), ("track", pa.string()),
    ("trial", pa.int32()), ("x", pa.float64()), ("y", pa.float64()), ("kind", pa.string()),
])
TRAINING_SCHEMA = pa.schema([
    ("experiment", pa.string()), ("method", pa.string()), ("track", pa.string()),
    ("trial", pa.int32()), ("parameter", pa.string()), ("parameter_value", pa.float64()),
    ("rollout", pa.int32()), ("outcome", pa.string()), ("num_steps", pa.int32()),
    ("expert_steps", pa.int32()),
    ("num_kept", pa.int32()), ("dataset_kept", pa.int64()), ("relabelled", pa.int64()),
    ("loss", pa.float64()),
])


def training_log(unit_path: Path) -> list[dict[str, Any]]:
    """The per-rollout training records of one unit, in rollout order (columns of ``training``).

    ``rollout`` is 1-based here (checkpoint n is evaluated right after rollout n); duplicates of a
    resumed unit resolve to the later record (see :mod:`megadagger.experiments.rolloutlog`).
    ``relabelled`` counts the samples already in the training set whose action label conflict
    resolution replaced after this rollout (0 for methods without a resolver). Returns [] when
    the unit has no log.
    """
    out = []
    for rec in read_rollout_log(Path(unit_path) / "log.jsonl"):
        loss = rec.get("loss")
        resolver = rec.get("resolver") or {}
        out.append({
            "rollout": int(rec["rollout"]) + 1, "outcome": str(rec.get("outcome")),
            "num_steps": int(rec.get("num_steps") or 0), "expert_steps": int(rec.get("expert_steps") or 0),
            "num_kept": int(rec.get("num_kept") or 0), "dataset_kept": int(rec.get("dataset_kept") or 0),
            "relabelled": int(resolver.get("old_replaced") or 0),
            "loss": float("nan") if loss is None else float(loss)})
    return out


def _eval_rows(base: dict[str, Any], ev: dict[str, Any], checkpoint: int) -> list[dict[str, Any]]:
    rows = []
    for m in RATE_METRICS + EXTRA_METRICS:
        if m in ev:
            v = ev[m]
            rows.append({**base, "checkpoint": checkpoint, "metric": m,
                         "value": float("nan") if v is None else float(v)})
    return rows


def collect_results(out: Path, protocols, planned) -> dict[str, Any]:
    """Gather every finished unit of ``planned`` into the tables; returns them as row lists."""
    out = Path(out)
    rows: list[dict[str, Any]] = []
    coll: list[dict[str, Any]] = []
    training: list[dict[str, Any]] = []
    runs: dict[str, dict[str, Any]] = {}
    missing = 0
    for pu in planned:
        u = pu.unit
        f = unit_dir(out, u.uid) / "result.json"
        if not f.exists():
            missing += 1
            continue
        res = json.loads(f.read_text())
        pv = None if np.isnan(u.parameter_value) else u.parameter_value
        method = u.method if u.kind != "expert" else f"expert-{u.expert_index + 1}"
        base = {"experiment": pu.experiment, "method": method, "track": u.track, "trial": u.trial,
                "parameter": u.parameter, "parameter_value": pv}
        if pu.role == "curve":
            for ev in res["checkpoints"]:
                rows += _eval_rows(base, ev, int(ev["checkpoint"]))
            final_ck = max(int(ev["checkpoint"]) for ev in res["checkpoints"])
            for m in DATASET_METRICS:
                rows.append({**base, "checkpoint": final_ck, "metric": f"dataset_{m}",
                             "value": float(res["dataset"][m])})
            training += [{**base, **rec} for rec in training_log(unit_dir(out, u.uid))]
        elif pu.role in ("expert", "policy"):
            ev = res["evaluation"]
            ck = int(res.get("checkpoint", 0))
            rows += _eval_rows(base, ev, ck)
            if "evaluation_authors" in res:  # the same episodes counted the authors' way
                rows += [{**r, "metric": f"{r['metric']}{AUTHORS_SUFFIX}"}
                         for r in _eval_rows(base, res["evaluation_authors"], ck)
                         if r["metric"] in RATE_METRICS]
            coll += [{"experiment": pu.experiment, "method": method, "track": u.track, "trial": u.trial,
                      "x": c["x"], "y": c["y"], "kind": c["kind"]} for c in ev.get("collisions", [])]
        # role "source": only in the runs table
        prov = res.get("provenance", {})
        r = runs.setdefault(u.uid, {
            "uid": u.uid, "kind": u.kind, "experiments": "", "method": method, "track": u.track,
            "trial": u.trial, "seed": u.seed, "parameter": u.parameter, "parameter_value": pv,
            "config": json.dumps(res.get("method_config") or u.to_json(), sort_keys=True),
            "git_commit": prov.get("git_commit"), "versions": json.dumps(prov.get("versions", {}), sort_keys=True),
            "wall_time_s": float(res.get("wall_time_s", float("nan"))), "finished": res.get("finished")})
        names = set(filter(None, r["experiments"].split(",")))
        names.add(pu.experiment)
        r["experiments"] = ",".join(sorted(names))
    _write_table(rows, out / "results", RESULTS_SCHEMA)
    _write_table(list(runs.values()), out / "runs", RUNS_SCHEMA)
    _write_table(coll, out / "collisions", COLLISIONS_SCHEMA)
    _write_table(training, out / "training", TRAINING_SCHEMA)
    return {"results": rows, "runs": list(runs.values()), "collisions": coll, "training": training,
            "missing_units": missing}


def load_results(out: str | Path) -> dict[str, list[dict[str, Any]]]:
    """Read the tables of a results directory back as row lists.

    ``training`` is optional (directories written before it existed have none): it is then [].
    """
    out = Path(out)
    tables = {}
    for name in ("results", "runs", "collisions", "training"):
        f = out / f"{name}.parquet"
        if not f.exists() and name == "training":
            tables[name] = []
        elif not f.exists():
            raise FileNotFoundError(f"{f}: no results table here; run `megadagger reproduce --out {out}` first")
        else:
            tables[name] = pq.read_table(f).to_pylist()
    return tables


def select(rows: list[dict[str, Any]], **where: Any) -> list[dict[str, Any]]:
    return [r for r in rows if all(r.get(k) == v for k, v in where.items())]


def curve(rows: list[dict[str, Any]], experiment: str, method: str, track: str, metric: str,
          parameter_value: float | None = None) -> dict[int, np.ndarray]:
    """checkpoint -> values over trials."""
    out: dict[int, list[float]] = {}
    for r in rows:
        if (r["experiment"] == experiment and r["method"] == method and r["track"] == track
                and r["metric"] == metric and (parameter_value is None or r["parameter_value"] == parameter_value)):
            out.setdefault(int(r["checkpoint"]), []).append(r["value"])
    return {k: np.asarray(v) for k, v in sorted(out.items())}


def headline_table(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Method-comparison: per (track, method) the best checkpoint by mean overtake rate, with CIs."""
    table = []
    tracks = sorted({r["track"] for r in rows if r["experiment"] == "method-comparison"})
    methods = []
    for r in rows:
        if r["experiment"] == "method-comparison" and r["method"] not in methods:
            methods.append(r["method"])
    for track in tracks:
        for m in methods:
            ov = curve(rows, "method-comparison", m, track, "overtake_rate")
            co = curve(rows, "method-comparison", m, track, "collision_rate")
            if not ov:
                continue
            best = max(ov, key=lambda k: (float(np.mean(ov[k])), -float(np.mean(co[k])), -k))
            final = max(ov)
            n_eval = int(curve(rows, "method-comparison", m, track, "n")[best][0])
            o = rate_ci(ov[best], n_eval)
            c = rate_ci(co[best], n_eval)
            table.append({"track": track, "method": m, "checkpoint": best, "trials": int(ov[best].size),
                          "overtake": o[0], "overtake_lo": o[1], "overtake_hi": o[2],
                          "collision": c[0], "collision_lo": c[1], "collision_hi": c[2], "ci": o[3],
                          "final_checkpoint": final, "final_overtake": float(np.mean(ov[final])),
                          "final_collision": float(np.mean(co[final]))})
    return table
