"""How far each rollout's expert labels sit from the other rollouts' labels in the same states.

    python scripts/episode_label_bias.py DATASET [--k 16] [--p-undesired 0.5] [--out FILE.json]

For every kept sample of a training dataset (``dataset.parquet`` of ``megadagger train``) the
median recorded label of its ``k`` nearest kept samples *from other rollouts* is taken
(observations standardised per feature; exact neighbours, ``scipy.spatial.cKDTree``). A sample's
deviation is its label minus that median, per action dimension, in units of the racing task's
gate thresholds (0.1 rad, 1.0 m/s). A rollout's *bias* is the mean deviation of its samples
(``(act_dim,)``): a demonstration whose labels are systematically off those of the other
demonstrations in the same states has a large bias, whatever its single labels look like.

The script then asks how well the bias tells the experts' undesired episodes apart (the racing
task's ground truth, each expert's P(U) draw per episode seed:
``megadagger.experts.lane_switcher.undesired_draw``), as ROC AUCs of several per-rollout scores. It is an analysis of where the labels that the label
oracle drops (docs/results/conflict-similarity, *How much there is to gain*) could be found by a
method that lacks the ground truth, not a method.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import rankdata

GATE_THRESHOLDS = (0.1, 1.0)  # RacingTask.gate_thresholds: |d steer| rad, |d speed| m/s


def rollout_label_bias(obs: np.ndarray, action: np.ndarray, rollout_id: np.ndarray,
                       tolerance: np.ndarray, k: int = 16, min_neighbours: int = 4
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Per-rollout mean label deviation from the neighbours in other rollouts.

    Args:
        obs: ``(n, d)`` observations; action: ``(n, a)`` labels; rollout_id: ``(n,)`` integers.
        tolerance: ``(a,)`` the unit of each action dimension.
        k: neighbours per sample, all from rollouts other than the sample's own.
        min_neighbours: samples with fewer such neighbours among the nearest ``k + 4k`` are skipped.

    Returns:
        ``(rollouts, bias)``: the rollout ids in ascending order ``(R,)`` and their mean
        deviation ``(R, a)`` (NaN for a rollout none of whose samples had enough neighbours).
    """
    obs = np.asarray(obs, np.float64)
    act = np.asarray(action, np.float64)
    rid = np.asarray(rollout_id, np.int64)
    tol = np.asarray(tolerance, np.float64)
    z = (obs - obs.mean(0)) / (obs.std(0) + 1e-9)
    q = min(len(z), k + 4 * k)
    _, idx = cKDTree(z).query(z, k=q)
    idx = np.asarray(idx).reshape(len(z), q)
    other = rid[idx] != rid[:, None]
    # the first k neighbours from other rollouts, in distance order
    rank = np.cumsum(other, axis=1)
    use = other & (rank <= k)
    enough = use.sum(1) >= min_neighbours
    dev = np.full(act.shape, np.nan)
    for i in np.flatnonzero(enough):
        dev[i] = (act[i] - np.median(act[idx[i, use[i]]], axis=0)) / tol
    rolls = np.unique(rid)
    bias = np.full((len(rolls), act.shape[1]), np.nan)
    for j, r in enumerate(rolls):
        v = dev[(rid == r) & enough]
        if len(v):
            bias[j] = v.mean(0)
    return rolls, bias


def roc_auc(score: np.ndarray, positive: np.ndarray) -> float:
    """Probability that a positive scores above a negative (ties count half); NaN scores left out."""
    score, positive = np.asarray(score, float), np.asarray(positive, bool)
    keep = ~np.isnan(score)
    score, positive = score[keep], positive[keep]
    n1, n0 = int(positive.sum()), int((~positive).sum())
    if not n1 or not n0:
        return float("nan")
    r = rankdata(score)
    return float((r[positive].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--k", type=int, default=16)
    ap.add_argument("--p-undesired", type=float, default=0.5)
    ap.add_argument("--expert-seeds", default="5392,6313,5065,7682,4864")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    from megadagger.experts.lane_switcher import undesired_draw
    from megadagger.il.dataset import Dataset, Status

    ds = Dataset.load(a.dataset)
    seeds = [int(s) for s in a.expert_seeds.split(",")]
    keep = ds.column("status") == Status.KEPT
    rid = ds.column("rollout_id")[keep]
    rolls, bias = rollout_label_bias(ds.column("obs")[keep], ds.column("original_action")[keep], rid,
                                     np.asarray(GATE_THRESHOLDS), k=a.k)
    rec = {int(r["rollout_id"]): r for r in ds.rollouts}
    undesired = np.array([undesired_draw(seeds[int(rec[r]["expert_id"])], rec[r]["seed"], a.p_undesired)
                          for r in rolls])
    scores = {"largest |bias| over the action dimensions": np.abs(bias).max(1)}
    for d, name in enumerate(("steering", "speed")[: bias.shape[1]]):
        scores[f"|bias|, {name}"] = np.abs(bias[:, d])
        scores[f"bias, {name} (signed: labels above the neighbours')"] = bias[:, d]
    out = {"dataset": str(a.dataset), "k": a.k, "rollouts": int(len(rolls)),
           "undesired_rollouts": int(undesired.sum()),
           "auc": {name: roc_auc(s, undesired) for name, s in scores.items()}}
    for name, v in out["auc"].items():
        print(f"AUC {v:.3f}  {name}")
    print(f"{out['rollouts']} rollouts with kept samples, {out['undesired_rollouts']} undesired")
    if a.out:
        a.out.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
