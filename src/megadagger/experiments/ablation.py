"""Numbers of an ablation (protocol kind ``ablation``): per-arm curves, summaries, churn and the
paired difference against the baseline arm.

Rows of an ablation in the results / training tables carry the arm's name in ``parameter``.
Trial ``t`` of every arm trains with seed ``protocol.seed + t`` (same episodes, same initial
network), so arm and baseline are *paired by trial*: the difference is taken trial by trial and
its interval is a Student-t interval over those per-trial differences (n - 1 degrees of freedom).
Trials present in only one of the two arms are left out of the difference (partial runs).
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from megadagger.experiments.results import held_out_best, pick_checkpoint, trial_grid
from megadagger.experiments.stats import mean_ci, rate_ci

__all__ = ["arm_grid", "arm_summary", "churn_summary", "paired_difference", "per_trial"]


def arm_grid(rows: list[dict[str, Any]], experiment: str, arm: str, method: str, track: str,
             metric: str) -> tuple[list[int], list[int], np.ndarray]:
    """(trials, checkpoints, values): ``values[i, j]`` is ``metric`` of trial ``trials[i]`` at
    checkpoint ``checkpoints[j]`` for one arm and method (NaN where missing); lists sorted."""
    return trial_grid(rows, experiment, method, track, metric, parameter=arm)


def per_trial(trials: list[int], grid: np.ndarray, which: str) -> dict[int, float]:
    """Trial -> one number of its curve: ``"final"`` (the last checkpoint with a value) or
    ``"mean"`` (the mean over its checkpoints). ``grid`` is (trials, checkpoints)."""
    out: dict[int, float] = {}
    for i, t in enumerate(trials):
        row = grid[i][np.isfinite(grid[i])]
        if row.size == 0:
            continue
        if which == "final":
            out[t] = float(row[-1])
        elif which == "mean":
            out[t] = float(row.mean())
        else:
            raise ValueError(f"per_trial: which must be 'final' or 'mean', not {which!r}")
    return out


def paired_difference(arm: dict[int, float], baseline: dict[int, float]) -> dict[str, Any]:
    """Arm minus baseline, trial by trial (same trial = same seed).

    Args:
        arm, baseline: trial -> value (e.g. a rate in [0, 1]).
    Returns: ``trials`` (paired, sorted), ``diffs`` (arm - baseline per trial), ``mean`` and the
    two-sided 95% Student-t interval ``lo`` / ``hi`` over the differences (NaN with one pair;
    all NaN with none), and ``n``.
    """
    trials = sorted(t for t in set(arm) & set(baseline)
                    if np.isfinite(arm[t]) and np.isfinite(baseline[t]))
    d = np.asarray([arm[t] - baseline[t] for t in trials], dtype=np.float64)
    m, lo, hi = mean_ci(d)
    return {"trials": trials, "diffs": d.tolist(), "mean": m, "lo": lo, "hi": hi, "n": len(trials)}


def _ci(rates: np.ndarray, n_eval: int) -> tuple[float, float, float]:
    r = np.asarray(rates, dtype=np.float64)
    r = r[np.isfinite(r)]
    if r.size == 0:
        return (float("nan"),) * 3
    m, lo, hi, _ = rate_ci(r, n_eval)
    return m, lo, hi


def arm_summary(rows: list[dict[str, Any]], experiment: str, arm: str, method: str,
                track: str) -> dict[str, Any] | None:
    """Best / mean / final overtake and collision rates of one arm and method, with 95% intervals
    (``rate_ci``: t over trials for >= 3 trials, else Wilson over pooled episodes).

    The best checkpoint is held out with >= 2 trials (each trial scored at the checkpoint picked
    on the others, :func:`~megadagger.experiments.results.held_out_best`), in-sample with one.
    None when the arm has no evaluations.
    """
    trials, cks, ov = arm_grid(rows, experiment, arm, method, track, "overtake_rate")
    if not cks:
        return None
    _, cks_c, co = arm_grid(rows, experiment, arm, method, track, "collision_rate")
    _, _, nn = arm_grid(rows, experiment, arm, method, track, "n")
    if cks_c != cks:
        raise ValueError(f"results table: arm {arm} ({method}, {track}): overtake and collision rates at "
                         "different checkpoints")
    n_eval = int(np.nanmax(nn)) if nn.size and np.isfinite(nn).any() else 100
    if len(trials) >= 2:
        _, o_best, c_best = held_out_best(cks, ov, co)
        selection = "held out"
    else:
        j = cks.index(pick_checkpoint(cks, ov, co))
        o_best, c_best = ov[:, j], co[:, j]
        selection = "same episodes"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=RuntimeWarning)
        mean_o, mean_c = np.nanmean(ov, axis=1), np.nanmean(co, axis=1)
    return {"arm": arm, "method": method, "track": track, "trials": trials, "checkpoints": cks,
            "selection": selection, "final_checkpoint": cks[-1],
            "best_overtake": _ci(o_best, n_eval), "best_collision": _ci(c_best, n_eval),
            "mean_overtake": _ci(mean_o, n_eval * len(cks)), "mean_collision": _ci(mean_c, n_eval * len(cks)),
            "final_overtake": _ci(ov[:, -1], n_eval), "final_collision": _ci(co[:, -1], n_eval)}


def churn_summary(training: list[dict[str, Any]], experiment: str, arm: str, method: str,
                  track: str) -> dict[str, Any] | None:
    """Label churn and loss of one arm from the training table, mean over trials, first / last tenth.

    ``relabelled`` is the share of the stored training set (``dataset_kept - num_kept``) whose
    labels conflict resolution rewrote after a rollout; ``loss`` the mean minibatch MSE of the
    update after it; ``size`` the training-set size after the last rollout. None without records.
    """
    sel = [r for r in training if r["experiment"] == experiment and r["parameter"] == arm
           and r["method"] == method and r["track"] == track]
    if not sel:
        return None
    n = max(int(r["rollout"]) for r in sel)
    trials = sorted({int(r["trial"]) for r in sel})
    loss, churn, size = (np.full((len(trials), n), np.nan) for _ in range(3))
    for r in sel:
        i, j = trials.index(int(r["trial"])), int(r["rollout"]) - 1
        loss[i, j] = r["loss"]
        size[i, j] = r["dataset_kept"]
        stored = r["dataset_kept"] - r["num_kept"]
        if stored > 0:
            churn[i, j] = (r["relabelled"] or 0) / stored
    k = max(1, n // 10)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=RuntimeWarning)
        return {"trials": len(trials), "rollouts": n,
                "churn_first": float(np.nanmean(churn[:, :k])), "churn_last": float(np.nanmean(churn[:, -k:])),
                "loss_first": float(np.nanmean(loss[:, :k])), "loss_last": float(np.nanmean(loss[:, -k:])),
                "size_end": float(np.nanmean(size[:, -1]))}
