"""The data filter against random truncation (paper Fig. 5, Table II)."""

from __future__ import annotations

import math

import numpy as np

from megadagger.experiments import paper
from megadagger.experiments.report._base import ReportBase
from megadagger.experiments.report._format import (
    COLORS,
    METHOD_LABELS,
    _holds,
    _quiet_nanmean,
    _slug,
    _verdict,
    plt,
)
from megadagger.experiments.results import curve, select


class FilterStudy(ReportBase):
    """Fig. 5 and Table II: rates by P(U) and the removal ratio r_β."""

    def filter_study(self) -> None:
        if "filter-study" not in self.experiments():
            return
        self.md.append("## Data filter against random truncation (paper Fig. 5, Table II)\n")
        for track in self._tracks_in_protocol_order("filter-study"):
            self._filter_study_track(track)

    def _filter_study_track(self, track: str) -> None:
        """Fig. 5 and Table II on one track: final-checkpoint rates by P(U), removal ratio r_β."""
        rows = select(self.rows, experiment="filter-study", track=track)
        where = self.label(track)
        r_beta_by_pu: dict[float, float] = {}
        fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
        final: dict[tuple[str, float], dict[str, float]] = {}
        for m in ("hg-dagger-filter", "hg-dagger-random-trunc"):
            pus = sorted({r["parameter_value"] for r in rows if r["method"] == m})
            for metric, ax in (("overtake_rate", axes[0]), ("collision_rate", axes[1])):
                xs, ys = [], []
                for pu in pus:
                    c = curve(rows, "filter-study", m, track, metric, pu)
                    if not c:  # not finished yet (partial run)
                        continue
                    xs.append(pu)
                    ys.append(float(np.mean(c[max(c)])))
                    final.setdefault((m, pu), {})[metric] = ys[-1]
                ax.plot(xs, ys, "-o", color=COLORS[m], label=METHOD_LABELS[m])
            with _quiet_nanmean():
                r_beta = [float(np.mean([r["value"] for r in rows if r["method"] == m and r["parameter_value"] == pu
                                         and r["metric"] == "dataset_removal_ratio"] or [np.nan])) for pu in pus]
            if m == "hg-dagger-filter":
                axes[2].plot(pus, r_beta, "-o", color=COLORS[m], label="ours")
                axes[2].plot(list(paper.TABLE_II_REMOVAL_RATIO), list(paper.TABLE_II_REMOVAL_RATIO.values()), "--k", label="paper Table II")
                r_beta_by_pu = dict(zip(pus, r_beta, strict=True))
        for ax, t in zip(axes, ("overtakes (final checkpoint)", "collisions (final checkpoint)", "removal ratio r_β"), strict=True):
            ax.set_title(t)
            ax.set_xlabel("P(U)")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        fig.suptitle(where)
        self.fig(fig, f"fig5_filter_study_{_slug(track)}",
                 f"Filter study on {where}: HG-DAgger + data filter vs random truncation to the same size.")
        pus = sorted({pu for (_, pu) in final})
        self.md.append(f"Removal ratio r_β on {where}, beside the paper's Table II:\n")
        self.md.append("| P(U) | " + " | ".join(f"{p:g}" for p in pus) + " |")
        self.md.append("|---" * (len(pus) + 1) + "|")
        self.md.append("| r_β ours | " + " | ".join(f"{r_beta_by_pu.get(p, float('nan')):.2f}" for p in pus) + " |")
        self.md.append("| r_β paper | " + " | ".join(f"{paper.TABLE_II_REMOVAL_RATIO.get(round(p, 1), float('nan')):.2f}" for p in pus) + " |")
        self.md.append("")
        both = [p for p in pus if ("hg-dagger-filter", p) in final and ("hg-dagger-random-trunc", p) in final]
        wins = sum(final[("hg-dagger-filter", p)]["overtake_rate"] > final[("hg-dagger-random-trunc", p)]["overtake_rate"]
                   for p in both)
        rates = [final[(m, p)]["overtake_rate"] for p in both for m in ("hg-dagger-filter", "hg-dagger-random-trunc")]
        self.findings.append(f"Fig. 5, {where}: the filter overtakes more than random truncation at {wins} of {len(both)} "
                             f"P(U) values (paper: all) — {_verdict(_holds(wins == len(both), *rates) if both else None)}.")
        rb = [r_beta_by_pu[p] for p in pus if not math.isnan(r_beta_by_pu.get(p, float("nan")))]
        if len(rb) < 2:
            return
        self.findings.append(f"Table II, {where}: r_β grows with P(U) — {_verdict(bool(np.all(np.diff(rb) >= -0.02)))} "
                             f"(ours {rb[0]:.2f}→{rb[-1]:.2f}, paper 0.22→0.82).")
