"""Ablation experiments: curves of every arm, summaries, churn and paired differences."""

from __future__ import annotations

import numpy as np

from megadagger.experiments.report._base import ReportBase
from megadagger.experiments.report._format import (
    METHOD_LABELS,
    _fmt_ci,
    _fmt_diff,
    _pct,
    _slug,
    plt,
)
from megadagger.experiments.results import select
from megadagger.experiments.stats import mean_ci


class Ablations(ReportBase):
    """Every experiment of kind ``ablation`` in the manifest."""

    def ablations(self) -> None:
        """Every ablation experiment: curves of all arms, best / mean / final, churn, paired differences."""
        for name, proto in self.manifest.get("protocols", {}).items():
            if proto.get("kind") == "ablation" and select(self.rows, experiment=name):
                self._ablation(name, proto)

    def _ablation(self, name: str, proto: dict) -> None:
        from megadagger.experiments import ablation as ab

        rows = select(self.rows, experiment=name)
        training = [r for r in self.tables.get("training", []) if r["experiment"] == name]
        base = proto.get("baseline_arm", "baseline")
        planned_trials = int(proto.get("trials", 0))
        arms = [(a["name"], m) for a in proto.get("arms", []) for m in a["methods"]]
        self.md.append(f"## Ablation: {name}\n")
        if proto.get("description"):
            self.md.append(proto["description"].strip() + "\n")
        self.md.append(f"Arms are paired with the baseline arm `{base}` by trial (trial t trains with seed "
                       f"{proto.get('seed', 0)} + t in every arm); {planned_trials} trial(s) planned per arm. "
                       "Arms with fewer finished trials are shown with their count.\n")
        for track in self._tracks_in_protocol_order(name):
            have = [(a, m) for a, m in arms if ab.arm_grid(rows, name, a, m, track, "overtake_rate")[1]]
            if not have:
                continue
            waiting = [f"{a} ({METHOD_LABELS.get(m, m)})" for a, m in arms if (a, m) not in have]
            if waiting:
                self.md.append(f"On {self.label(track)}, no finished trial yet (0 of {planned_trials}): "
                               + ", ".join(waiting) + ".\n")
            fig, axes = plt.subplots(1, 2, figsize=(12, 4))
            for a, m in have:
                k = arms.index((a, m))  # colour fixed by the protocol, not by which arms have finished
                for ax, metric in zip(axes, ("overtake_rate", "collision_rate"), strict=True):
                    trials, cks, g = ab.arm_grid(rows, name, a, m, track, metric)
                    stats_ = [mean_ci(g[:, j]) for j in range(len(cks))]
                    mu = np.array([s_[0] for s_ in stats_])
                    lo = np.array([s_[1] for s_ in stats_])
                    hi = np.array([s_[2] for s_ in stats_])
                    style = "-" if m == "mega-dagger" else "--"
                    line, = ax.plot(cks, mu, style, marker="o", ms=3, color=f"C{k}",
                                    label=f"{a}: {METHOD_LABELS.get(m, m)} ({len(trials)})")
                    if np.isfinite(lo).any():
                        ax.fill_between(cks, np.clip(lo, 0, 1), np.clip(hi, 0, 1), color=line.get_color(), alpha=0.15)
            for ax, t in zip(axes, ("overtake rate", "collision rate"), strict=True):
                ax.set_title(t)
                ax.set_xlabel("training rollouts")
                ax.set_ylim(0, 1)
                ax.grid(alpha=0.3)
            axes[0].legend(fontsize=7, loc="best")
            self.fig(fig, f"{_slug(name)}_{_slug(track)}", f"{name} on {self.label(track)}: mean over trials with "
                     "95% t-bands (≥ 2 trials); arm, method and number of trials in the legend.")
            self.md.append("| arm | method | trials | best overtake (held out) | mean overtake | final overtake "
                           "| best collision | mean collision | final collision |")
            self.md.append("|---|---|---|---|---|---|---|---|---|")
            for a, m in have:
                s_ = ab.arm_summary(rows, name, a, m, track)
                if s_ is None:
                    continue
                nt = f"{len(s_['trials'])}" + ("" if len(s_["trials"]) >= planned_trials else f" of {planned_trials}")
                sel = "" if s_["selection"] == "held out" else " (in-sample)"
                self.md.append(f"| {a} | {METHOD_LABELS.get(m, m)} | {nt} | {_fmt_ci(*s_['best_overtake'])}{sel} "
                               f"| {_fmt_ci(*s_['mean_overtake'])} | {_fmt_ci(*s_['final_overtake'])} "
                               f"| {_fmt_ci(*s_['best_collision'])} | {_fmt_ci(*s_['mean_collision'])} "
                               f"| {_fmt_ci(*s_['final_collision'])} |")
            self.md.append("")
            self.md.append("| arm | method | trials | stored labels rewritten per rollout, first / last tenth "
                           "| loss, first / last tenth | samples kept at the end |")
            self.md.append("|---|---|---|---|---|---|")
            for a, m in have:
                c = ab.churn_summary(training, name, a, m, track)
                if c is None:
                    continue
                self.md.append(f"| {a} | {METHOD_LABELS.get(m, m)} | {c['trials']} | {_pct(c['churn_first'])} / "
                               f"{_pct(c['churn_last'])} | {c['loss_first']:.3f} / {c['loss_last']:.3f} "
                               f"| {c['size_end']:,.0f} |")
            self.md.append("")
            self.md.append(f"Paired difference against `{base}` (arm − baseline, same trial seed; mean and 95% "
                           "Student-t interval over the per-trial differences; per-trial values in brackets):\n")
            self.md.append("| arm | method | pairs | final overtake | mean overtake over checkpoints "
                           "| final collision | mean collision over checkpoints |")
            self.md.append("|---|---|---|---|---|---|---|")
            for a, m in have:
                if a == base:
                    continue
                cells, npairs = [], 0
                for metric in ("overtake_rate", "collision_rate"):
                    ta, _, ga = ab.arm_grid(rows, name, a, m, track, metric)
                    tb, _, gb = ab.arm_grid(rows, name, base, m, track, metric)
                    for which in ("final", "mean"):
                        if not tb:
                            cells.append("no baseline")
                            continue
                        d = ab.paired_difference(ab.per_trial(ta, ga, which), ab.per_trial(tb, gb, which))
                        npairs = d["n"]
                        per = ", ".join(f"{100 * x:+.0f}" for x in d["diffs"])
                        cells.append(f"{_fmt_diff(d['mean'], d['lo'], d['hi'])} [{per}]")
                self.md.append(f"| {a} | {METHOD_LABELS.get(m, m)} | {npairs} | " + " | ".join(cells) + " |")
            self.md.append("")
            self.md.append("Label churn is the share of the stored training set whose action labels conflict resolution "
                           "replaced after one rollout (0 for methods without it, and for `relabel_stored: false`). "
                           "Differences are in percentage points; an interval that excludes 0 is a paired effect at "
                           "the 95% level given these trials.\n")
