"""Method comparison: learning curves (paper Fig. 6) and the headline table."""

from __future__ import annotations

import numpy as np

from megadagger.experiments import paper
from megadagger.experiments.report._base import ReportBase
from megadagger.experiments.report._format import (
    COLORS,
    METHOD_LABELS,
    _fmt_ci,
    _fmt_diff,
    _pct,
    _slug,
    plt,
)
from megadagger.experiments.report.verdicts import fig6_findings
from megadagger.experiments.results import (
    RANKING_REFERENCES,
    curve,
    headline_table,
    ranking_table,
    select,
)
from megadagger.experiments.stats import rate_ci


class MethodComparison(ReportBase):
    """Fig. 6 learning curves, the headline table and the side-by-side with the authors' curves, for
    every experiment of kind ``method-comparison`` (the paper's ``method-comparison`` and others,
    e.g. ``method-zoo``, which also get a ranking with paired differences)."""

    def method_comparison(self) -> None:
        for experiment in self.comparison_experiments():
            self._comparison_section(experiment)

    def _comparison_section(self, experiment: str) -> None:
        """One experiment's section; the paper's ``method-comparison`` keeps the Fig. 6 title and names."""
        fig6 = experiment == "method-comparison"
        if fig6:
            self.md.append("## Method comparison (paper Fig. 6)\n")
        else:
            self.md.append(f"## Method comparison: {experiment}\n")
            p = self.manifest.get("protocols", {}).get(experiment, {})
            if p:
                tr, ev = p.get("training", {}), p.get("evaluation", {})
                self.md.append(f"{len(p.get('methods', []))} methods, {p.get('trials', '?')} trials each (trial t "
                               f"trains with seed {p.get('seed', 0)} + t and is evaluated on the same episodes in "
                               f"every method, so methods are paired by trial), {tr.get('rollouts', '?')} training "
                               f"rollouts, a checkpoint every {tr.get('checkpoint_every', '?')} rollouts evaluated "
                               f"on {ev.get('rollouts', '?')} episodes.\n")
        tracks = self._tracks_in_protocol_order(experiment)
        methods = [m for m in METHOD_LABELS if select(self.rows, experiment=experiment, method=m)]
        generated = [t for t in tracks if paper.paper_map(t) is None]
        for track in tracks:
            same_map = paper.paper_map(track)
            # a generated track is drawn beside the paper's Map 1 (the first) or Map 2 (the second),
            # for scale only; one of the paper's maps beside its own published curves
            ref_map = same_map or (("Map 1", "Map 2")[generated.index(track)] if generated.index(track) < 2 else None)
            name = self.label(track)
            fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), sharex=True)
            for m in methods:
                for ax, metric, k in ((axes[0], "overtake_rate", 0), (axes[1], "collision_rate", 1)):
                    c = curve(self.rows, experiment, m, track, metric)
                    if not c:
                        continue
                    xs = np.array(sorted(c))
                    n_eval = int(curve(self.rows, experiment, m, track, "n")[xs[0]][0])
                    stats_ = [rate_ci(c[x], n_eval) for x in xs]
                    mean = np.array([s[0] for s in stats_])
                    ax.plot(xs, mean, "-o", ms=3, color=COLORS[m], label=METHOD_LABELS[m])
                    ax.fill_between(xs, [s[1] for s in stats_], [s[2] for s in stats_], color=COLORS[m], alpha=0.15)
                    ref = paper.fig6_reference(ref_map, m) if ref_map else {}
                    if ref:
                        ax.plot(list(ref), [v[k] for v in ref.values()], "--", color=COLORS[m],
                                alpha=0.8 if same_map else 0.5, lw=1.3 if same_map else 1,
                                label=f"{METHOD_LABELS[m]}, authors" if same_map else None)
            axes[0].set_title(f"overtakes — {name}")
            axes[1].set_title(f"collisions — {name}")
            for ax in axes:
                ax.set_xlabel("training rollouts")
                ax.set_ylim(-0.02, 1.02)
                ax.grid(alpha=0.3)
            handles, names = axes[0].get_legend_handles_labels()
            if same_map:  # ours and the authors' per method: below the plots, not over the curves
                fig.legend(handles, names, fontsize=7, loc="upper center", ncol=min(len(handles), 4),
                           bbox_to_anchor=(0.5, 0.0))
            else:
                axes[0].legend(fontsize=7, loc="best")
            if same_map:
                overlay = (f"; dashed: the authors' published curves on the same track ({same_map}, mean of 5 "
                           "trials, their counting: wall collisions only, rates clipped)")
            elif ref_map:
                overlay = (f"; dashed, for scale only: the authors' published {ref_map} curves (a different track)")
            else:
                overlay = ""
            self.fig(fig, f"fig6_{_slug(track)}" if fig6 else f"{_slug(experiment)}_{_slug(track)}",
                     f"Learning curves on {name}{'' if fig6 else f' ({experiment})'}: ours, mean over trials "
                     f"with 95% CI bands (solid){overlay}.")
        head = headline_table(self.rows, experiment)
        self._headline_section(head)
        if not fig6:
            for track in tracks:
                self._ranking_section(experiment, track)
        for track in tracks:
            if paper.paper_map(track):
                self._side_by_side(track, experiment)
        for track in tracks:
            rows = {r["method"]: r for r in head if r["track"] == track}
            self.findings += fig6_findings(self.label(track) if fig6 else f"{self.label(track)} ({experiment})", rows)

    def _ranking_section(self, experiment: str, track: str) -> None:
        """Every method of ``experiment`` on ``track`` ranked by the mean over checkpoints of its overtake
        rate (:func:`~megadagger.experiments.results.ranking_table`), with the paired differences."""
        present = dict.fromkeys(r["method"] for r in self.rows if r["experiment"] == experiment)
        ranked = ranking_table(self.rows, experiment, track,
                               methods=[*METHOD_LABELS, *(m for m in present if m not in METHOD_LABELS)])
        if not ranked:
            return
        refs = [m for m in RANKING_REFERENCES if any(r["method"] == m for r in ranked)]
        self.md.append(f"### {self.label(track)}: ranking ({experiment})\n")
        self.md.append("Methods ranked by the mean over checkpoints of the overtake rate (each trial's mean over its "
                       "checkpoints, then the mean over trials; ties: fewer collisions), with the two-sided 95% "
                       "Student-t interval over trials (clipped to [0, 100]; none with one trial). "
                       + (f"The difference to {' and to '.join(METHOD_LABELS[m] for m in refs)} is taken trial by "
                          "trial (trial t has the same training seed and evaluation episodes in every method), in "
                          "percentage points, with the t interval over the per-trial differences; an interval that "
                          "excludes 0 is a difference the trials resolve.\n" if refs else "\n"))
        cols = ["rank", "method", "trials", "mean over checkpoints: overtakes", "collisions",
                *(f"overtakes vs {METHOD_LABELS[m]}" for m in refs)]
        self.md.append("| " + " | ".join(cols) + " |")
        self.md.append("|---" * len(cols) + "|")
        for r in ranked:
            cells = [str(r["rank"]), METHOD_LABELS.get(r["method"], r["method"]), str(r["trials"]),
                     _fmt_ci(r["mean_overtake"], r["mean_overtake_lo"], r["mean_overtake_hi"]),
                     _fmt_ci(r["mean_collision"], r["mean_collision_lo"], r["mean_collision_hi"])]
            cells += ["—" if m == r["method"] else
                      _fmt_diff(r["diff"][m]["mean"], r["diff"][m]["lo"], r["diff"][m]["hi"]) for m in refs]
            self.md.append("| " + " | ".join(cells) + " |")
        self.md.append("")

    def _headline_section(self, head: list[dict]) -> None:
        """The best / mean / final table of every (track, method), with how the best was picked."""
        if not head:
            return
        ci = head[0]["ci"]
        spread = (" — an interval of the evaluation episodes only, blind to how much training seeds differ"
                  if ci.startswith("Wilson") else ", i.e. over training seeds")
        held = all(r["selection"] == "held out" for r in head)
        how = ("**Best checkpoint, held out:** each trial is scored at the checkpoint picked (highest mean overtake "
               "rate, ties: fewer collisions, then earlier) on the *other* trials' evaluations, so no episode that "
               "picks a checkpoint also scores it; the checkpoint column is the one picked on all trials (the one "
               "to deploy), with the trials' held-out picks in brackets where they differ."
               if held else
               "**Best checkpoint:** with a single trial it can only be picked on the episodes that score it, so "
               "its rate is optimistic (the maximum of noisy estimates); the mean and final columns are not.")
        self.md.append(f"{how} Mean: each trial's mean over all its checkpoints. Mean over trials with 95% CI "
                       f"({ci}{spread}):\n")
        self.md.append("| track | method | trials | best checkpoint | best: overtakes | best: collisions "
                       "| mean over checkpoints: overtakes / collisions | final checkpoint: overtakes / collisions |")
        self.md.append("|---|---|---|---|---|---|---|---|")
        for r in head:
            picks = sorted(set(r["fold_checkpoints"]))
            ck = str(r["checkpoint"]) + ("" if picks == [r["checkpoint"]] else f" ({', '.join(map(str, picks))})")
            self.md.append(
                f"| {self.label(r['track'])} | {METHOD_LABELS.get(r['method'], r['method'])} | {r['trials']} | {ck} | "
                f"{_fmt_ci(r['overtake'], r['overtake_lo'], r['overtake_hi'])} | "
                f"{_fmt_ci(r['collision'], r['collision_lo'], r['collision_hi'])} | "
                f"{_fmt_ci(r['mean_overtake'], r['mean_overtake_lo'], r['mean_overtake_hi'])} / "
                f"{_pct(r['mean_collision'])} | "
                f"{_fmt_ci(r['final_overtake'], r['final_overtake_lo'], r['final_overtake_hi'])} (at "
                f"{r['final_checkpoint']}) / {_pct(r['final_collision'])} |")
        self.md.append("")
        if held:
            gap = [r["insample_overtake"] - r["overtake"] for r in head]
            self.md.append(f"Picked and scored on the same episodes instead, the best checkpoint's overtake rate "
                           f"would read {100 * min(gap):+.1f} to {100 * max(gap):+.1f} points higher "
                           "(the selection optimism the held-out column removes).\n")

    def _side_by_side(self, track: str, experiment: str = "method-comparison") -> None:
        """Ours and the authors' Fig. 6 numbers at every checkpoint, on one of the paper's maps."""
        pm = paper.paper_map(track)
        methods = [m for m in METHOD_LABELS if paper.fig6_reference(pm, m)
                   and curve(self.rows, experiment, m, track, "overtake_rate")]
        if not methods:
            return
        ours_cks = sorted({int(r["checkpoint"]) for r in self.rows if r["experiment"] == experiment
                           and r["track"] == track and r["metric"] == "overtake_rate"})
        theirs = list(paper.FIG6_ROLLOUTS)
        cks = sorted(set(ours_cks) | set(theirs))
        both = sorted(set(ours_cks) & set(theirs))
        where = "" if experiment == "method-comparison" else f", {experiment}"
        self.md.append(f"### {self.label(track)}: ours beside the authors' published curves (same track{where})\n")
        note = ("" if set(ours_cks) == set(theirs) else
                f" Our run evaluated checkpoints {', '.join(map(str, ours_cks))}; the authors' every 100 rollouts "
                f"to 1000: {'only ' + ', '.join(map(str, both)) + (' is' if len(both) == 1 else ' are') if both else 'none is'} "
                "in both, and a dash marks a checkpoint one side does not have.")
        self.md.append(f"Overtake / collision rate by training rollouts: ours as the mean over trials with the 95% CI "
                       f"of the overtake rate, the authors' as published (mean of 5 trials, {pm}; they counted only "
                       f"wall collisions and clipped overtake + collision to at most 1).{note}\n")
        self.md.append("| training rollouts | " + " | ".join(f"{METHOD_LABELS[m]}: ours | authors" for m in methods) + " |")
        self.md.append("|---" * (1 + 2 * len(methods)) + "|")
        for ck in cks:
            cells = [str(ck)]
            for m in methods:
                ov = curve(self.rows, experiment, m, track, "overtake_rate")
                co = curve(self.rows, experiment, m, track, "collision_rate")
                ref = paper.fig6_reference(pm, m)
                if ck in ov:
                    n_eval = int(curve(self.rows, experiment, m, track, "n")[ck][0])
                    o = rate_ci(ov[ck], n_eval)
                    cells.append(f"{o[0]:.2f} [{o[1]:.2f}, {o[2]:.2f}] / {float(np.mean(co[ck])):.2f}")
                else:
                    cells.append("–")
                cells.append(f"{ref[ck][0]:.2f} / {ref[ck][1]:.2f}" if ck in ref else "–")
            self.md.append("| " + " | ".join(cells) + " |")
        self.md.append("")
        # the three summaries, the authors' computed the same way from their mean curve
        head = {r["method"]: r for r in headline_table(self.rows, experiment) if r["track"] == track}
        self.md.append("| method | best: ours (held out) / authors' peak | mean over checkpoints: ours / authors "
                       "| final: ours / authors |")
        self.md.append("|---|---|---|---|")
        for m in methods:
            r, ref = head[m], paper.fig6_reference(pm, m)
            a_ov = [v[0] for v in ref.values()]
            self.md.append(f"| {METHOD_LABELS[m]} | {_pct(r['overtake'])} / {_pct(max(a_ov))} (at "
                           f"{max(ref, key=lambda k: (ref[k][0], -ref[k][1], -k))}) | {_pct(r['mean_overtake'])} / "
                           f"{_pct(float(np.mean(a_ov)))} | {_pct(r['final_overtake'])} at {r['final_checkpoint']} / "
                           f"{_pct(a_ov[-1])} at {max(ref)} |")
        self.md.append("")
        span = ("" if set(ours_cks) == set(theirs) else
                f" Our summaries cover rollouts {ours_cks[0]}–{ours_cks[-1]}, the authors' {theirs[0]}–{theirs[-1]}: "
                "they describe different lengths of training.")
        self.md.append("The authors' peak is the maximum of their mean curve, picked and scored on the same "
                       "episodes (optimistic, like an in-sample best); ours is held out where there are two or "
                       f"more trials.{span}\n")
