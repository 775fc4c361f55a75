"""The report's numbers and verdicts on hand-made results tables: best-checkpoint selection
(picked on other episodes than those that score it), the Student-t / Wilson intervals, and every
Fig. 6 verdict (best, mean, final; the paper's order) tested both ways."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from megadagger.experiments.report import fig6_findings, fig6_verdicts, order_agrees, write_report
from megadagger.experiments.results import (
    COLLISIONS_SCHEMA,
    RESULTS_SCHEMA,
    RUNS_SCHEMA,
    _write_table,
    headline_table,
    held_out_best,
    pick_checkpoint,
)
from megadagger.experiments.stats import mean_ci, rate_ci

T_975_DF2 = 4.302652729749462  # Student t quantile 0.975, 2 degrees of freedom (tables: 4.303)


def write_tables(out: Path, curves: dict[str, list[list[float]]], checkpoints: list[int],
                 track: str = "twin-straights", n: int = 100, collisions: dict[str, list[list[float]]] | None = None
                 ) -> Path:
    """A method-comparison results directory: ``curves[method][trial][j]`` = overtake rate at
    ``checkpoints[j]``; collision rate = 1 - overtake unless given. No training table (as in
    directories written before it existed)."""
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for m, trials in curves.items():
        for t, ovs in enumerate(trials):
            base = {"experiment": "method-comparison", "method": m, "track": track, "trial": t,
                    "parameter": "", "parameter_value": None}
            for j, (ck, ov) in enumerate(zip(checkpoints, ovs, strict=True)):
                co = collisions[m][t][j] if collisions and m in collisions else 1.0 - ov
                rows += [{**base, "checkpoint": ck, "metric": "overtake_rate", "value": ov},
                         {**base, "checkpoint": ck, "metric": "collision_rate", "value": co},
                         {**base, "checkpoint": ck, "metric": "n", "value": float(n)}]
    _write_table(rows, out / "results", RESULTS_SCHEMA)
    _write_table([], out / "runs", RUNS_SCHEMA)
    _write_table([], out / "collisions", COLLISIONS_SCHEMA)
    (out / "manifest.json").write_text(json.dumps({"profile": "test", "experiments": ["method-comparison"]}))
    return out


# --------------------------------------------------------------------------- best checkpoint

def test_pick_checkpoint_by_mean_overtake_then_fewer_collisions_then_earlier() -> None:
    cks = [100, 200, 300]
    # means over the two trials: 0.5, 0.65, 0.75 -> 300
    assert pick_checkpoint(cks, np.array([[0.5, 0.7, 0.7], [0.5, 0.6, 0.8]]), np.zeros((2, 3))) == 300
    # 200 and 300 tie on overtakes (0.6): fewer collisions wins (300: 0.1 < 0.3)
    ov = np.array([[0.4, 0.6, 0.6]])
    assert pick_checkpoint(cks, ov, np.array([[0.1, 0.3, 0.1]])) == 300
    # a full tie (sums that differ in floating point: 0.1 + 0.2 vs 0.3) -> the earlier checkpoint
    assert pick_checkpoint(cks, np.array([[0.1, 0.3, 0.0], [0.2, 0.0, 0.1]]), np.zeros((2, 3))) == 100
    # a checkpoint without evaluations is never picked
    assert pick_checkpoint(cks, np.array([[0.2, np.nan, 0.1]]), np.zeros((1, 3))) == 100


# t0..t2 over checkpoints 100, 200, 300. In-sample (all trials): means 0.467, 0.633, 0.567 -> 200.
# Held out: trial 0 picked on trials 1, 2 (0.25, 0.70, 0.55 -> 200), scored 0.5; trial 1 on 0, 2
# (0.60, 0.65, 0.50 -> 200), scored 0.6; trial 2 on 0, 1 (0.55, 0.55, 0.65 -> 300), scored 0.4.
HAND = [[0.9, 0.5, 0.6], [0.2, 0.6, 0.7], [0.3, 0.8, 0.4]]


def test_held_out_best_scores_each_trial_at_the_checkpoint_the_other_trials_picked() -> None:
    ov = np.array(HAND)
    picks, o, c = held_out_best([100, 200, 300], ov, 1 - ov)
    assert picks == [200, 200, 300]
    np.testing.assert_allclose(o, [0.5, 0.6, 0.4])
    np.testing.assert_allclose(c, [0.5, 0.4, 0.6])
    with pytest.raises(ValueError, match="two trials"):
        held_out_best([100, 200, 300], ov[:1], 1 - ov[:1])


def test_headline_table_best_mean_final_on_a_hand_made_table(tmp_path: Path) -> None:
    out = write_tables(tmp_path, {"mega-dagger": HAND}, [100, 200, 300])
    from megadagger.experiments.results import load_results

    (r,) = headline_table(load_results(out)["results"])
    assert r["selection"] == "held out" and r["checkpoint"] == 200 and r["fold_checkpoints"] == [200, 200, 300]
    assert r["insample_overtake"] == pytest.approx((0.5 + 0.6 + 0.8) / 3)
    # held out: mean of 0.5, 0.6, 0.4 with the t interval over the 3 trials (sd 0.1)
    half = T_975_DF2 * 0.1 / math.sqrt(3)
    assert (r["overtake"], r["overtake_lo"], r["overtake_hi"]) == pytest.approx((0.5, 0.5 - half, 0.5 + half))
    assert r["collision"] == pytest.approx(0.5)
    # mean over checkpoints: per trial 2/3, 1/2, 1/2
    assert r["mean_overtake"] == pytest.approx((2 / 3 + 0.5 + 0.5) / 3)
    assert r["final_checkpoint"] == 300 and r["final_overtake"] == pytest.approx((0.6 + 0.7 + 0.4) / 3)
    # one trial: no held-out split is possible, and the row says so
    one = write_tables(tmp_path / "one", {"mega-dagger": HAND[:1]}, [100, 200, 300])
    (r1,) = headline_table(load_results(one)["results"])
    assert r1["selection"] == "same episodes" and r1["checkpoint"] == 100 and r1["overtake"] == pytest.approx(0.9)


# --------------------------------------------------------------------------- intervals

def test_mean_ci_is_the_student_t_interval() -> None:
    m, lo, hi = mean_ci(np.array([0.2, 0.4, 0.6]))  # sd 0.2, n 3
    half = T_975_DF2 * 0.2 / math.sqrt(3)  # 0.49683
    assert (m, lo, hi) == pytest.approx((0.4, 0.4 - half, 0.4 + half))
    assert half == pytest.approx(0.49683, abs=1e-5)
    m, lo, hi = mean_ci(np.array([0.7, np.nan]))  # one finite value: no interval
    assert m == pytest.approx(0.7) and math.isnan(lo) and math.isnan(hi)


def test_rate_ci_t_over_three_trials_clipped_wilson_pooled_below() -> None:
    m, lo, hi, label = rate_ci(np.array([0.2, 0.4, 0.6]), 100)
    assert label == "t over trials" and (m, lo, hi) == pytest.approx((0.4, 0.0, 0.4 + T_975_DF2 * 0.2 / math.sqrt(3)))
    # two trials of 10 episodes at 0.5 and 0.7: 12 of 20 pooled; Wilson by hand (z = 1.959964):
    # centre (0.6 + z²/40) / (1 + z²/20) = 0.58389, half z·sqrt(0.6·0.4/20 + z²/1600) / (1 + z²/20) = 0.19731
    m, lo, hi, label = rate_ci(np.array([0.5, 0.7]), 10)
    assert label.startswith("Wilson") and m == pytest.approx(0.6)
    assert lo == pytest.approx(0.38658, abs=1e-5) and hi == pytest.approx(0.78119, abs=1e-5)


# --------------------------------------------------------------------------- verdicts

def _rows(best: dict[str, float], mean: dict[str, float], final: dict[str, float]) -> dict[str, dict]:
    return {m: {"overtake": best[m], "mean_overtake": mean[m], "final_overtake": final[m], "selection": "held out"}
            for m in best}


PAPER_LIKE = {"mega-dagger": 0.8, "hg-dagger-filter": 0.6, "hg-dagger": 0.4, "dagger": 0.3, "bc": 0.2}


def test_order_verdict_both_ways() -> None:
    assert order_agrees(PAPER_LIKE) is True
    assert order_agrees({**PAPER_LIKE, "bc": 0.35}) is True  # the paper does not order DAgger and BC
    assert order_agrees({**PAPER_LIKE, "dagger": 0.5}) is False  # DAgger above HG-DAgger
    assert order_agrees({**PAPER_LIKE, "hg-dagger-filter": 0.8}) is False  # a tie is not "better"
    assert order_agrees({"mega-dagger": 0.2, "hg-dagger": 0.4}) is False
    assert order_agrees({"dagger": 0.3, "bc": 0.2}) is None  # one tier: nothing to order


def test_fig6_verdicts_agree_and_differ_for_best_mean_and_final() -> None:
    agree = fig6_verdicts(_rows(PAPER_LIKE, PAPER_LIKE, PAPER_LIKE))
    assert set(agree.values()) == {True} and len(agree) == 9
    # end of run: HG-DAgger overtakes most; the mean: HG-DAgger + filter above MEGA-DAgger
    final = {**PAPER_LIKE, "hg-dagger": 0.9}
    mean = {**PAPER_LIKE, "hg-dagger-filter": 0.85}
    v = fig6_verdicts(_rows(PAPER_LIKE, mean, final))
    assert v[("final", "mega>hg")] is False and v[("final", "order")] is False and v[("final", "mega>filter")] is True
    assert v[("mean", "mega>filter")] is False and v[("mean", "order")] is False and v[("mean", "mega>hg")] is True
    assert all(v[("best", c)] is True for c in ("mega>hg", "mega>filter", "order"))
    # the best checkpoint alone can differ too
    v = fig6_verdicts(_rows({**PAPER_LIKE, "mega-dagger": 0.1}, PAPER_LIKE, PAPER_LIKE))
    assert v[("best", "mega>hg")] is False and v[("best", "mega>filter")] is False and v[("mean", "order")] is True
    # a method that did not run: not measured
    v = fig6_verdicts(_rows({"mega-dagger": 0.5}, {"mega-dagger": 0.5}, {"mega-dagger": 0.5}))
    assert set(v.values()) == {None}


def _finding(text: str, words: str) -> str:
    return next(x for x in text.splitlines() if x.startswith("- Fig. 6, twin-straights, " + words))


def test_report_findings_say_agree_and_differ_from_the_saved_tables(tmp_path: Path) -> None:
    # two trials, checkpoints 100/200/300: MEGA-DAgger leads at its best and on average, but at the
    # end of the run HG-DAgger overtakes most
    curves = {"mega-dagger": [[0.9, 0.8, 0.3], [0.8, 0.9, 0.3]],
              "hg-dagger-filter": [[0.6, 0.5, 0.2], [0.5, 0.6, 0.2]],
              "hg-dagger": [[0.3, 0.2, 0.45], [0.2, 0.3, 0.45]],
              "dagger": [[0.1, 0.1, 0.1], [0.1, 0.1, 0.1]],
              "bc": [[0.1, 0.1, 0.15], [0.1, 0.1, 0.15]]}
    text = write_report(write_tables(tmp_path, curves, [100, 200, 300])).read_text()
    best = _finding(text, "best checkpoint (held out):")
    # held out: MEGA trial 0 at the checkpoint trial 1 picked (200) -> 0.8, trial 1 at 100 -> 0.8;
    # HG-DAgger's trials pick 300 for each other -> 0.45 (in-sample the best would read 0.45 too)
    assert "+35.0 points vs HG-DAgger (" in best and best.count("**agrees**") == 3 and "differs" not in best
    mean = _finding(text, "mean over checkpoints:")
    assert mean.count("**agrees**") == 3 and "differs" not in mean
    final = _finding(text, "final checkpoint:")
    assert "-15.0 points vs HG-DAgger (paper: about +45) — direction **differs**" in final
    assert "HG-DAgger + filter (paper: about +15) — direction **agrees**" in final
    assert "order (MEGA-DAgger > HG-DAgger + filter > HG-DAgger > DAgger, BC) — **differs**" in final
    assert "(ours: HG-DAgger 45.0% > MEGA-DAgger 30.0% > HG-DAgger + filter 20.0% > BC 15.0% > DAgger 10.0%)" in final
    # the headline table says the best is held out, and shows both trials' picks
    line = next(x for x in text.splitlines() if x.startswith("| twin-straights | MEGA-DAgger |"))
    assert "| 2 | 100 (100, 200) | 80.0% [" in line, line


def test_findings_show_ties_as_ties_and_say_when_the_best_is_not_held_out() -> None:
    rows = _rows({"mega-dagger": 0.5, "hg-dagger": 0.5}, {"mega-dagger": 0.5, "hg-dagger": 0.5},
                 {"mega-dagger": 0.6, "hg-dagger": 0.5})
    rows["mega-dagger"]["selection"] = "same episodes"
    best, mean, final = fig6_findings("ring", rows)
    assert best.startswith("Fig. 6, ring, best checkpoint (one trial: picked on the episodes that score it):")
    assert "+0.0 points vs HG-DAgger (paper: about +45) — direction **differs**" in best
    assert "(ours: MEGA-DAgger 50.0% = HG-DAgger 50.0%)" in mean
    assert "(ours: MEGA-DAgger 60.0% > HG-DAgger 50.0%)" in final and "**differs**" not in final
