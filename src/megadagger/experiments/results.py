"""The results store: one tidy table of numbers, a table of runs, a table of collision points.

* ``results.parquet`` / ``results.csv``: a row per (experiment, method, track, trial, checkpoint,
  parameter, parameter_value, metric, value). Expert rows have method ``expert-<k>`` and
  checkpoint 0; the learned policy of Table III / Fig. 7 has its best checkpoint. With
  ``evaluation.counting: both`` those rows also carry ``<rate>_authors`` metrics: the same
  evaluation counted the authors' way (``scenarios.evaluate``). Rows of an
  ablation hold the arm's name in ``parameter`` (``parameter_value`` empty).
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
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from megadagger.experiments.rolloutlog import read_rollout_log
from megadagger.experiments.stats import rate_ci
from megadagger.experiments.units import unit_dir

__all__ = ["RATE_METRICS", "collect_results", "comparison_experiments", "headline_table", "held_out_best",
           "load_results", "pick_checkpoint", "ranking_table", "training_log", "trial_grid"]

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
    ("finished", pa.string()), ("cpu_model", pa.string()), ("numerics_platform", pa.string()),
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
                "parameter": getattr(pu, "arm", "") or u.parameter, "parameter_value": pv}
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
            "wall_time_s": float(res.get("wall_time_s", float("nan"))), "finished": res.get("finished"),
            "cpu_model": prov.get("cpu_model"), "numerics_platform": prov.get("numerics_platform")})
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


def trial_grid(rows: list[dict[str, Any]], experiment: str, method: str, track: str, metric: str,
               parameter_value: float | None = None, parameter: str | None = None
               ) -> tuple[list[int], list[int], np.ndarray]:
    """(trials, checkpoints, values) with ``values[i, j]`` the metric of trial ``trials[i]`` at
    checkpoint ``checkpoints[j]`` (NaN where that evaluation is missing); both lists sorted.
    ``parameter_value`` / ``parameter`` (e.g. an ablation arm's name) keep only those rows."""
    sel = [r for r in rows if r["experiment"] == experiment and r["method"] == method and r["track"] == track
           and r["metric"] == metric and (parameter_value is None or r["parameter_value"] == parameter_value)
           and (parameter is None or r["parameter"] == parameter)]
    trials = sorted({int(r["trial"]) for r in sel})
    cks = sorted({int(r["checkpoint"]) for r in sel})
    grid = np.full((len(trials), len(cks)), np.nan)
    for r in sel:
        grid[trials.index(int(r["trial"])), cks.index(int(r["checkpoint"]))] = r["value"]
    return trials, cks, grid


def pick_checkpoint(checkpoints: list[int], overtake: np.ndarray, collision: np.ndarray) -> int:
    """The best checkpoint of a learning curve: the highest mean overtake rate over the given trials,
    ties broken by the lower mean collision rate, then by the earlier checkpoint.

    ``overtake`` and ``collision`` are (trials, checkpoints) arrays of rates; NaN cells (missing
    evaluations) are ignored, and a checkpoint with no value at all is never picked.
    """
    ov = np.atleast_2d(np.asarray(overtake, dtype=np.float64))
    co = np.atleast_2d(np.asarray(collision, dtype=np.float64))
    if ov.shape != co.shape or ov.shape[1] != len(checkpoints):
        raise ValueError(f"pick_checkpoint: {len(checkpoints)} checkpoints but rate arrays of shape "
                         f"{ov.shape} and {co.shape}")
    cands = []
    for j, ck in enumerate(checkpoints):
        o, c = ov[:, j], co[:, j]
        if np.isfinite(o).any():
            # rounded so that equal rates reached by different sums compare equal
            cands.append((-round(float(np.nanmean(o)), 12), round(float(np.nanmean(c)), 12), ck))
    if not cands:
        raise ValueError("pick_checkpoint: no checkpoint has an evaluation")
    return min(cands)[2]


def held_out_best(checkpoints: list[int], overtake: np.ndarray, collision: np.ndarray
                  ) -> tuple[list[int], np.ndarray, np.ndarray]:
    """The best checkpoint scored on episodes other than those that picked it (leave one trial out).

    For each trial ``i`` the checkpoint is picked (:func:`pick_checkpoint`) on the other trials'
    evaluations only, and scored with trial ``i``'s own evaluation at that checkpoint. Returns the
    picked checkpoint per trial and the per-trial overtake and collision rates there (arrays of
    length trials). Needs at least two trials (raises ValueError otherwise).
    """
    ov = np.asarray(overtake, dtype=np.float64)
    co = np.asarray(collision, dtype=np.float64)
    n = ov.shape[0]
    if n < 2:
        raise ValueError("held_out_best needs at least two trials: with one, the checkpoint can only be "
                         "picked on the episodes that score it")
    picks, o_out, c_out = [], np.empty(n), np.empty(n)
    for i in range(n):
        others = [k for k in range(n) if k != i]
        ck = pick_checkpoint(checkpoints, ov[others], co[others])
        j = checkpoints.index(ck)
        picks.append(ck)
        o_out[i], c_out[i] = ov[i, j], co[i, j]
    return picks, o_out, c_out


def _ci_entry(prefix: str, rates: np.ndarray, n_eval: int) -> dict[str, Any]:
    r = np.asarray(rates, dtype=np.float64)
    r = r[np.isfinite(r)]
    if r.size == 0:
        return {prefix: float("nan"), f"{prefix}_lo": float("nan"), f"{prefix}_hi": float("nan")}
    m, lo, hi, _ = rate_ci(r, n_eval)
    return {prefix: m, f"{prefix}_lo": lo, f"{prefix}_hi": hi}


def comparison_experiments(rows: list[dict[str, Any]], manifest: dict[str, Any] | None = None) -> list[str]:
    """The experiments of protocol kind ``method-comparison`` that have rows in ``rows``.

    ``"method-comparison"`` (the paper's Fig. 6) comes first, then the others in the order the
    results directory's ``manifest`` lists their protocols. Without a manifest entry an experiment
    counts only if it is named ``"method-comparison"``.
    """
    present = {r["experiment"] for r in rows}
    kinds = {name: (p or {}).get("kind") for name, p in ((manifest or {}).get("protocols") or {}).items()}
    names = ["method-comparison"] + [n for n in kinds if n != "method-comparison"]
    return [n for n in names if n in present and (n == "method-comparison" or kinds.get(n) == "method-comparison")]


def headline_table(rows: list[dict[str, Any]], experiment: str = "method-comparison") -> list[dict[str, Any]]:
    """Method comparison: per (track, method) the best, the mean over checkpoints and the final checkpoint.

    Each row has, with 95% intervals (``rate_ci``: t over trials for >= 3 trials, else Wilson):

    * ``overtake`` / ``collision`` (+ ``_lo`` / ``_hi``): the best checkpoint's rates. With two or
      more trials they are **held out** (``selection == "held out"``, :func:`held_out_best`): each
      trial is scored at the checkpoint picked on the other trials. With one trial they are the
      rates at the checkpoint picked on those same episodes (``selection == "same episodes"``,
      optimistic). ``fold_checkpoints``: the checkpoint each trial was scored at.
    * ``checkpoint``: the checkpoint picked on all trials (the one to deploy), with its in-sample
      rates ``insample_overtake`` / ``insample_collision`` (optimistic: the maximum of noisy estimates).
    * ``mean_overtake`` / ``mean_collision``: each trial's mean over all its checkpoints, then over trials.
    * ``final_overtake`` / ``final_collision`` at ``final_checkpoint`` (the last one).

    ``experiment``: which experiment's rows (any of kind ``method-comparison``).
    """
    table = []
    tracks = sorted({r["track"] for r in rows if r["experiment"] == experiment})
    methods = []
    for r in rows:
        if r["experiment"] == experiment and r["method"] not in methods:
            methods.append(r["method"])
    for track in tracks:
        for m in methods:
            trials, cks, ov = trial_grid(rows, experiment, m, track, "overtake_rate")
            if not cks:
                continue
            _, cks_c, co = trial_grid(rows, experiment, m, track, "collision_rate")
            _, cks_n, nn = trial_grid(rows, experiment, m, track, "n")
            if cks_c != cks:
                raise ValueError(f"results table: {m} on {track} has overtake and collision rates at different checkpoints")
            n_eval = int(np.nanmax(nn)) if nn.size else 0
            best = pick_checkpoint(cks, ov, co)
            jb, jf = cks.index(best), len(cks) - 1
            if len(trials) >= 2:
                folds, o_ho, c_ho = held_out_best(cks, ov, co)
                selection = "held out"
            else:
                folds, o_ho, c_ho = [best], ov[:, jb], co[:, jb]
                selection = "same episodes"
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", category=RuntimeWarning)
                mean_o, mean_c = np.nanmean(ov, axis=1), np.nanmean(co, axis=1)
            row: dict[str, Any] = {
                "track": track, "method": m, "checkpoint": best, "trials": len(trials),
                "selection": selection, "fold_checkpoints": folds, "checkpoints": cks,
                "ci": rate_ci(ov[:, jb][np.isfinite(ov[:, jb])], n_eval)[3],
                "insample_overtake": float(np.nanmean(ov[:, jb])),
                "insample_collision": float(np.nanmean(co[:, jb])),
                "final_checkpoint": cks[jf]}
            row |= _ci_entry("overtake", o_ho, n_eval) | _ci_entry("collision", c_ho, n_eval)
            row |= _ci_entry("mean_overtake", mean_o, n_eval * len(cks))
            row |= _ci_entry("mean_collision", mean_c, n_eval * len(cks))
            row |= _ci_entry("final_overtake", ov[:, jf], n_eval) | _ci_entry("final_collision", co[:, jf], n_eval)
            table.append(row)
    return table


#: the methods every other is compared with, trial by trial, in :func:`ranking_table`
RANKING_REFERENCES = ("mega-dagger", "hg-dagger-filter")


def ranking_table(rows: list[dict[str, Any]], experiment: str, track: str,
                  methods: list[str] | None = None,
                  references: tuple[str, ...] = RANKING_REFERENCES) -> list[dict[str, Any]]:
    """The methods of one experiment and track ranked by their mean over checkpoints of the
    overtake rate, best first.

    Each trial's curve is summarised by its mean over the checkpoints it has (NaN ignored); the
    row's ``mean_overtake`` is the mean of those over trials with a two-sided 95% Student-t
    interval over trials (``mean_overtake_lo`` / ``_hi``, clipped to [0, 1]; NaN with one trial),
    and likewise ``mean_collision``. ``per_trial``: trial -> that trial's mean overtake rate.
    For every method of ``references`` present on the track, ``diff[ref]`` is this method minus
    ``ref``, paired by trial (trial t has the same training seed and evaluation episodes in every
    method; :func:`megadagger.experiments.ablation.paired_difference`: ``mean``, ``lo``, ``hi``,
    ``n``, in rate units) -- absent for the reference itself. Ties in the mean are broken by the
    lower mean collision rate, then by the order of ``methods`` (default: first appearance in
    ``rows``). Methods without an evaluation on the track are left out.
    """
    from megadagger.experiments.ablation import paired_difference, per_trial
    from megadagger.experiments.stats import mean_ci

    if methods is None:
        methods = list(dict.fromkeys(r["method"] for r in rows if r["experiment"] == experiment))
    summaries: dict[str, dict[str, Any]] = {}
    for m in methods:
        trials, cks, ov = trial_grid(rows, experiment, m, track, "overtake_rate")
        if not cks or not np.isfinite(ov).any():
            continue
        t_c, _, co = trial_grid(rows, experiment, m, track, "collision_rate")
        o_t, c_t = per_trial(trials, ov, "mean"), per_trial(t_c, co, "mean")
        mo, lo, hi = mean_ci(np.asarray(list(o_t.values())))
        mc, clo, chi = mean_ci(np.asarray(list(c_t.values())))
        summaries[m] = {"method": m, "trials": len(o_t), "checkpoints": cks, "per_trial": o_t,
                        "mean_overtake": mo, "mean_overtake_lo": max(0.0, lo) if np.isfinite(lo) else lo,
                        "mean_overtake_hi": min(1.0, hi) if np.isfinite(hi) else hi,
                        "mean_collision": mc, "mean_collision_lo": max(0.0, clo) if np.isfinite(clo) else clo,
                        "mean_collision_hi": min(1.0, chi) if np.isfinite(chi) else chi}
    order = {m: i for i, m in enumerate(methods)}
    ranked = sorted(summaries.values(), key=lambda r: (-round(r["mean_overtake"], 12),
                                                       round(r["mean_collision"], 12), order[r["method"]]))
    for rank, r in enumerate(ranked, start=1):
        r["rank"] = rank
        r["diff"] = {ref: paired_difference(r["per_trial"], summaries[ref]["per_trial"])
                     for ref in references if ref in summaries and ref != r["method"]}
    return ranked
