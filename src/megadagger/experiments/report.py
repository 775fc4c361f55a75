"""``megadagger report DIR``: figures and tables of a results directory, beside the paper's numbers.

Reads only the saved tables (``results.parquet``, ``runs.parquet``, ``collisions.parquet``,
``manifest.json``), so a report can be re-rendered anywhere. Writes ``DIR/report.md``,
``DIR/report.html`` and ``DIR/figures/*.png``. Every comparison states plainly whether our
result agrees with the paper's claim, and the report ends with the differences we know of that
can explain disagreements.
"""

from __future__ import annotations

import contextlib
import json
import math
import warnings
from collections.abc import Iterator
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from megadagger.experiments import paper  # noqa: E402
from megadagger.experiments.results import curve, headline_table, load_results, select  # noqa: E402
from megadagger.experiments.stats import mean_ci, rate_ci  # noqa: E402

__all__ = ["PAPER_ORDER", "SUMMARIES", "fig6_findings", "fig6_verdicts", "order_agrees", "track_caveats",
           "write_report"]

METHOD_LABELS = {"mega-dagger": "MEGA-DAgger", "hg-dagger-filter": "HG-DAgger + filter",
                 "hg-dagger": "HG-DAgger", "dagger": "DAgger", "bc": "BC",
                 "hg-dagger-random-trunc": "HG-DAgger + random truncation", "iwr": "IWR",
                 "ensemble-dagger": "EnsembleDAgger", "thrifty-dagger": "ThriftyDAgger",
                 "ileed": "ILEED-style", "ileed-filter": "ILEED-style + filter"}
COLORS = {"mega-dagger": "C3", "hg-dagger-filter": "C0", "hg-dagger": "C2", "dagger": "C1", "bc": "C4",
          "hg-dagger-random-trunc": "C7", "iwr": "C5",
          "ensemble-dagger": "C6", "thrifty-dagger": "C8", "ileed": "C9", "ileed-filter": "tab:olive"}


# The paper's Fig. 6 order (a lower tier above every higher tier): MEGA-DAgger > HG-DAgger + filter >
# HG-DAgger > DAgger, BC ("DAgger and BC worst"; the paper does not order those two).
PAPER_ORDER = {"mega-dagger": 0, "hg-dagger-filter": 1, "hg-dagger": 2, "dagger": 3, "bc": 3}
# the summaries of a learning curve that the verdicts check: key, words, headline_table column
SUMMARIES = (("best", "best checkpoint (held out)", "overtake"),
             ("mean", "mean over checkpoints", "mean_overtake"),
             ("final", "final checkpoint", "final_overtake"))


def order_agrees(values: dict[str, float]) -> bool | None:
    """Whether overtake rates ``values`` (method -> rate) follow the paper's order :data:`PAPER_ORDER`.

    Every pair of present methods in different tiers must be strictly ordered (a tie counts as
    differing); methods outside the order are ignored. None when fewer than two tiers are present.
    """
    present = [m for m, v in values.items() if m in PAPER_ORDER and v is not None and not math.isnan(v)]
    if len({PAPER_ORDER[m] for m in present}) < 2:
        return None
    return all(values[a] > values[b] for a in present for b in present if PAPER_ORDER[a] < PAPER_ORDER[b])


def fig6_verdicts(rows: dict[str, dict]) -> dict[tuple[str, str], bool | None]:
    """The Fig. 6 verdicts of one track from its :func:`headline_table` rows (method -> row).

    Keys ``(summary, check)``: summary in ``best`` / ``mean`` / ``final`` (:data:`SUMMARIES`), check
    ``mega>hg`` (MEGA-DAgger overtakes more than HG-DAgger), ``mega>filter`` (more than HG-DAgger +
    filter) and ``order`` (:func:`order_agrees` over all methods). True = agrees with the paper,
    False = differs, None = not measured (a method missing).
    """
    out: dict[tuple[str, str], bool | None] = {}
    for key, _, col in SUMMARIES:
        v = {m: r[col] for m, r in rows.items()}
        for check, other in (("mega>hg", "hg-dagger"), ("mega>filter", "hg-dagger-filter")):
            ok = None
            if "mega-dagger" in v and other in v and not (math.isnan(v["mega-dagger"]) or math.isnan(v[other])):
                ok = bool(v["mega-dagger"] > v[other])
            out[(key, check)] = ok
        out[(key, "order")] = order_agrees(v)
    return out


def fig6_findings(track_name: str, rows: dict[str, dict]) -> list[str]:
    """One finding per summary (best, mean, final) of a track, from :func:`fig6_verdicts`."""
    verdicts = fig6_verdicts(rows)
    lines = []
    for key, words, col in SUMMARIES:
        if key == "best" and any(r["selection"] != "held out" for r in rows.values()):
            words = "best checkpoint (one trial: picked on the episodes that score it)"
        v = {m: r[col] for m, r in rows.items()}
        parts = []
        for check, other, claim in (("mega>hg", "hg-dagger", "fig6_mega_minus_hg"),
                                    ("mega>filter", "hg-dagger-filter", "fig6_mega_minus_filter")):
            if verdicts[(key, check)] is None:
                continue
            d = v["mega-dagger"] - v[other]
            parts.append(f"MEGA-DAgger overtakes {100 * d:+.1f} points vs {METHOD_LABELS[other]} (paper: about "
                         f"+{100 * paper.CLAIMS[claim]:.0f}) — direction {_verdict(verdicts[(key, check)])}")
        if verdicts[(key, "order")] is not None:
            ranked = sorted((m for m in v if m in PAPER_ORDER), key=lambda m: -v[m])
            ours = f"{METHOD_LABELS[ranked[0]]} {_pct(v[ranked[0]])}"
            for prev, m in zip(ranked[:-1], ranked[1:], strict=True):
                ours += f" {'>' if v[prev] > v[m] else '='} {METHOD_LABELS[m]} {_pct(v[m])}"
            parts.append(f"the paper's order (MEGA-DAgger > HG-DAgger + filter > HG-DAgger > DAgger, BC) — "
                         f"{_verdict(verdicts[(key, 'order')])} (ours: {ours})")
        if parts:
            lines.append(f"Fig. 6, {track_name}, {words}: " + "; ".join(parts) + ".")
    return lines


def track_caveats(tracks: list[str]) -> list[str]:
    """The report's "known differences" lines that depend on which tracks ran (markdown bullets).

    The generated-track caveat appears only when a track is not one of the paper's maps
    (:func:`megadagger.experiments.paper.paper_map`); a paper map gets a line saying it is the same
    track as the authors'.
    """
    labels = paper.track_labels(sorted(tracks))
    ours = [labels[t] for t in sorted(tracks) if paper.paper_map(t) is None]
    theirs = [(labels[t], paper.paper_map(t)) for t in sorted(tracks) if paper.paper_map(t) is not None]
    lines = []
    if ours:
        one = len(ours) == 1
        lines.append(f"- **Tracks.** {', '.join(ours)} {'is' if one else 'are'} the project's own generated "
                     f"track{'' if one else 's'}, not the paper's Map 1/Map 2 (which cannot ship with the project): "
                     f"the paper's numbers beside {'it' if one else 'them'} are from a different track. Pass `--tracks <F1TENTH directory>` "
                     "to run on the paper's maps.")
    for name, pm in theirs:
        src = paper.PAPER_MAPS[pm]["source"]
        lines.append(f"- **Tracks.** {name} is the paper's {pm} ({src}): the authors' published numbers are "
                     "compared on the same track.")
    return lines


def _pct(x: float) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}%"


def _fmt_ci(m: float, lo: float, hi: float) -> str:
    if math.isnan(lo):
        return _pct(m)
    return f"{_pct(m)} [{100 * lo:.0f}, {100 * hi:.0f}]"


def _verdict(ok: bool | None) -> str:
    return {True: "**agrees**", False: "**differs**", None: "not measured"}[ok]


def _holds(ok: bool, *values: float) -> bool | None:
    """``ok``, unless a value it was computed from is NaN or inf: then None ("not measured"), so
    that a non-finite rate never passes (nor fails) a comparison with the paper."""
    return bool(ok) if all(math.isfinite(float(v)) for v in values) else None


class _Report:
    def __init__(self, out: Path) -> None:
        self.out = out
        self.fig_dir = out / "figures"
        self.fig_dir.mkdir(parents=True, exist_ok=True)
        self.md: list[str] = []
        self.tables = load_results(out)
        self.rows = self.tables["results"]
        mpath = out / "manifest.json"
        self.manifest = json.loads(mpath.read_text()) if mpath.exists() else {}
        self.findings: list[str] = []
        self.labels = paper.track_labels(sorted({r["track"] for r in self.rows}))

    def label(self, track: str) -> str:
        """The track's name in tables, figures and findings (never a filesystem path)."""
        return self.labels.get(track) or paper.track_label(track)

    def fig(self, fig, name: str, caption: str) -> None:
        path = self.fig_dir / f"{name}.png"
        from megadagger.io.figures import save_figure

        save_figure(fig, path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        self.md.append(f"![{caption}](figures/{name}.png)\n\n*{caption}*\n")

    def _tracks_in_protocol_order(self, experiment: str) -> list[str]:
        """The experiment's tracks in the order its protocol lists them (else sorted)."""
        from megadagger.tracks import DEFAULT_TRACK

        have = {r["track"] for r in select(self.rows, experiment=experiment)}
        listed = self.manifest.get("protocols", {}).get(experiment, {}).get("tracks", [])
        order = [DEFAULT_TRACK if t == "default" else t for t in listed]
        return [t for t in order if t in have] + sorted(have - set(order))

    def experiments(self) -> list[str]:
        return sorted({r["experiment"] for r in self.rows})

    # -------------------------------------------------------------- sections
    def header(self) -> None:
        partial = self.md[:]
        self.md.clear()
        runs = self.tables["runs"]
        commits = sorted({r["git_commit"] or "unknown" for r in runs})
        wall = sum(r["wall_time_s"] or 0.0 for r in runs)
        self.md += [
            "# MEGA-DAgger reproduction report\n",
            f"Profile: **{self.manifest.get('profile', '?')}**; experiments: "
            f"{', '.join(self.manifest.get('experiments', self.experiments()))}; "
            f"{len(runs)} units of work, {wall / 60:.1f} CPU-minutes in total; git commit(s): "
            f"{', '.join(commits)}.\n",
            f"Paper numbers are cited from {paper.CITATION}. Rates are fractions of evaluation "
            "episodes; an episode ends at the first overtake, collision (wall or opponent) or the "
            "8 s limit, so our overtake + collision + timeout = 1 (the authors clipped their rates "
            "and counted only wall collisions).\n",
        ]
        self.md += partial

    def method_comparison(self) -> None:
        if "method-comparison" not in self.experiments():
            return
        self.md.append("## Method comparison (paper Fig. 6)\n")
        tracks = self._tracks_in_protocol_order("method-comparison")
        methods = [m for m in METHOD_LABELS if select(self.rows, experiment="method-comparison", method=m)]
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
                    c = curve(self.rows, "method-comparison", m, track, metric)
                    if not c:
                        continue
                    xs = np.array(sorted(c))
                    n_eval = int(curve(self.rows, "method-comparison", m, track, "n")[xs[0]][0])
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
            self.fig(fig, f"fig6_{_slug(track)}", f"Learning curves on {name}: ours, mean over trials with 95% CI "
                     f"bands (solid){overlay}.")
        head = headline_table(self.rows)
        self._headline_section(head)
        for track in tracks:
            if paper.paper_map(track):
                self._side_by_side(track)
        for track in tracks:
            rows = {r["method"]: r for r in head if r["track"] == track}
            self.findings += fig6_findings(self.label(track), rows)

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

    def _side_by_side(self, track: str) -> None:
        """Ours and the authors' Fig. 6 numbers at every checkpoint, on one of the paper's maps."""
        pm = paper.paper_map(track)
        methods = [m for m in METHOD_LABELS if paper.fig6_reference(pm, m)
                   and curve(self.rows, "method-comparison", m, track, "overtake_rate")]
        if not methods:
            return
        ours_cks = sorted({int(r["checkpoint"]) for r in self.rows if r["experiment"] == "method-comparison"
                           and r["track"] == track and r["metric"] == "overtake_rate"})
        theirs = list(paper.FIG6_ROLLOUTS)
        cks = sorted(set(ours_cks) | set(theirs))
        both = sorted(set(ours_cks) & set(theirs))
        self.md.append(f"### {self.label(track)}: ours beside the authors' published curves (same track)\n")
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
                ov = curve(self.rows, "method-comparison", m, track, "overtake_rate")
                co = curve(self.rows, "method-comparison", m, track, "collision_rate")
                ref = paper.fig6_reference(pm, m)
                if ck in ov:
                    n_eval = int(curve(self.rows, "method-comparison", m, track, "n")[ck][0])
                    o = rate_ci(ov[ck], n_eval)
                    cells.append(f"{o[0]:.2f} [{o[1]:.2f}, {o[2]:.2f}] / {float(np.mean(co[ck])):.2f}")
                else:
                    cells.append("–")
                cells.append(f"{ref[ck][0]:.2f} / {ref[ck][1]:.2f}" if ck in ref else "–")
            self.md.append("| " + " | ".join(cells) + " |")
        self.md.append("")
        # the three summaries, the authors' computed the same way from their mean curve
        head = {r["method"]: r for r in headline_table(self.rows) if r["track"] == track}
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

    def training_diagnostics(self) -> None:
        """Per-rollout training records of the method comparison: loss, data and expert share."""
        rows = [r for r in self.tables.get("training", []) if r["experiment"] == "method-comparison"]
        if not rows:
            return
        self.md.append("### Training diagnostics\n")
        window = 25
        tracks = sorted({r["track"] for r in rows})
        methods = [m for m in METHOD_LABELS if any(r["method"] == m for r in rows)]
        summary = []
        for track in tracks:
            fig, axes = plt.subplots(1, 3, figsize=(14, 3.6), sharex=True)
            for m in methods:
                sel = [r for r in rows if r["track"] == track and r["method"] == m]
                if not sel:
                    continue
                n = max(r["rollout"] for r in sel)
                trials = sorted({r["trial"] for r in sel})
                grid = {k: np.full((len(trials), n), np.nan) for k in ("loss", "dataset_kept", "share", "relabel")}
                resolves = any(r.get("relabelled") for r in sel)  # tables written before the column: no
                for r in sel:
                    i, j = trials.index(r["trial"]), r["rollout"] - 1
                    grid["loss"][i, j] = r["loss"]
                    grid["dataset_kept"][i, j] = r["dataset_kept"]
                    grid["share"][i, j] = r["expert_steps"] / r["num_steps"] if r["num_steps"] else np.nan
                    stored = r["dataset_kept"] - r["num_kept"]
                    if resolves and stored > 0:
                        grid["relabel"][i, j] = (r.get("relabelled") or 0) / stored
                xs = np.arange(1, n + 1)
                for ax, key in zip(axes, ("loss", "dataset_kept", "share"), strict=True):
                    with _quiet_nanmean():
                        y = np.nanmean(grid[key], axis=0)
                    if key != "dataset_kept":
                        y = _rolling_nanmean(y, window)
                    ax.plot(xs, y, color=COLORS[m], label=f"{METHOD_LABELS[m]} ({len(trials)})")
                k = max(1, n // 10)
                with _quiet_nanmean():
                    summary.append((track, m, len(trials), float(np.nanmean(grid["loss"][:, :k])),
                                    float(np.nanmean(grid["loss"][:, -k:])),
                                    float(np.nanmean(grid["dataset_kept"][:, -1])),
                                    float(np.nanmean(grid["share"][:, -k:])),
                                    float(np.nanmean(grid["relabel"][:, :k])) if resolves else None,
                                    float(np.nanmean(grid["relabel"][:, -k:])) if resolves else None))
            for ax, t in zip(axes, (f"training loss (MSE, rolling mean of {window})", "samples kept for training",
                                    f"share of steps the expert drove (rolling {window})"), strict=True):
                ax.set_title(t, fontsize=9)
                ax.set_xlabel("training rollouts")
                ax.grid(alpha=0.3)
            axes[0].legend(fontsize=7, loc="best")
            self.fig(fig, f"training_{_slug(track)}", f"Training on {self.label(track)}, mean over trials (number of trials in "
                     "the legend): the mean minibatch loss of the update after each rollout, the training-set size, and "
                     "how much of each rollout the expert drove.")
        self.md.append("| track | method | trials | loss, first / last tenth of training | samples kept at the end "
                       "| expert share, last tenth | stored labels rewritten per rollout, first / last tenth "
                       "| overtake swing between checkpoints: observed / evaluation noise |")
        self.md.append("|---|---|---|---|---|---|---|---|")
        for track, m, nt, l0, l1, size, share, rw0, rw1 in summary:
            obs_swing, noise_swing = self._checkpoint_swing(track, m)
            rewritten = _pct(None) if rw0 is None else f"{_pct(rw0)} / {_pct(rw1)}"
            self.md.append(f"| {self.label(track)} | {METHOD_LABELS[m]} | {nt} | {l0:.3f} / {l1:.3f} | {size:,.0f} | {_pct(share)} "
                           f"| {rewritten} | {_pct(obs_swing)} / {_pct(noise_swing)} |")
        self.md.append("")
        self.md.append("The swing is the mean absolute change of a trial's overtake rate from one checkpoint to the "
                       "next; the noise column is what the evaluation episodes alone would give if the policy had not "
                       "changed (binomial, E|Δ| = √(2/π)·√(2p(1−p)/n)). A swing well above the noise means the "
                       "policy's behaviour itself changes between checkpoints, so single checkpoints, and the best "
                       "one above all, are unreliable summaries of a trial.\n")
        self.md.append("A loss that grows while the data grows means the labels contradict each other: similar "
                       "observations carry different actions (several experts, or one expert that sometimes drives "
                       "badly). Conflict resolution (MEGA-DAgger) exists to remove exactly those contradictions. "
                       "The rewritten column is the share of the stored training set whose action labels the "
                       "resolver replaced after one rollout: when it is large, the regression targets themselves "
                       "move from one rollout to the next even while the loss stays low.\n")

    def _checkpoint_swing(self, track: str, method: str) -> tuple[float, float]:
        """Mean |Δ overtake rate| between consecutive checkpoints of a trial, and its noise-only value."""
        rows = [r for r in self.rows if r["experiment"] == "method-comparison" and r["track"] == track
                and r["method"] == method and r["metric"] in ("overtake_rate", "n")]
        by_trial: dict[int, dict[int, dict[str, float]]] = {}
        for r in rows:
            by_trial.setdefault(r["trial"], {}).setdefault(r["checkpoint"], {})[r["metric"]] = r["value"]
        observed, noise = [], []
        for cks in by_trial.values():
            seq = [cks[k] for k in sorted(cks)]
            for a, b in zip(seq[:-1], seq[1:], strict=True):
                observed.append(abs(b["overtake_rate"] - a["overtake_rate"]))
                p_ = 0.5 * (a["overtake_rate"] + b["overtake_rate"])
                noise.append(math.sqrt(2 / math.pi) * math.sqrt(2 * p_ * (1 - p_) / a["n"]))
        if not observed:
            return float("nan"), float("nan")
        return float(np.mean(observed)), float(np.mean(noise))

    def experts_table(self) -> None:
        if "experts-table" not in self.experiments():
            return
        self.md.append("## MEGA-DAgger against its experts (paper Table III)\n")
        rows = select(self.rows, experiment="experts-table")
        tracks = sorted({r["track"] for r in rows})
        for track in tracks:
            names = sorted({r["method"] for r in rows if r["track"] == track},
                           key=lambda n: (n.startswith("expert"), n))
            trials = sorted({r["trial"] for r in rows if r["track"] == track})
            where = ("" if paper.paper_map(track) else
                     ": the paper's numbers are from its own maps, a different track")
            self.md.append(f"Track {self.label(track)}, trials {', '.join(str(t) for t in trials)} (mean ± std over "
                           f"trials; experts pooled: mean ± std over every expert × trial; paper in parentheses{where}). "
                           "The policy is scored on held-out episodes, not those its checkpoint was picked on.\n")
            self.md.append("| | " + " | ".join(_label(n) for n in names) + " | experts pooled |")
            self.md.append("|---" * (len(names) + 2) + "|")
            line = {}
            for metric, k in (("collision_rate", 0), ("overtake_rate", 2)):
                cells = []
                pooled: list[float] = []
                for n in names:
                    v = np.array([r["value"] for r in rows if r["track"] == track and r["method"] == n
                                  and r["metric"] == metric])
                    if n.startswith("expert"):
                        pooled += v.tolist()
                    p = paper.TABLE_III.get(n)
                    ref = f" ({p[k]:.3f} ± {p[k + 1]:.3f})" if p else ""
                    cells.append(f"{v.mean():.3f} ± {_std(v)}{ref}" if v.size else "–")
                    line[(n, metric)] = float(v.mean()) if v.size else float("nan")
                pv = np.array(pooled)
                p = paper.TABLE_III["experts-pooled"]
                cells.append((f"{pv.mean():.3f} ± {_std(pv)}" if pv.size else "–") + f" ({p[k]:.3f} ± {p[k + 1]:.3f})")
                line[("pooled", metric)] = float(pv.mean()) if pv.size else float("nan")
                self.md.append(f"| {metric.replace('_rate', 's')} | " + " | ".join(cells) + " |")
            self.md.append("")
            self._experts_table_authors(rows, track, names)
            experts = [n for n in names if n.startswith("expert")]
            if ("mega-dagger", "collision_rate") in line and experts:
                cs = [line[(n, "collision_rate")] for n in ("mega-dagger", *experts)]
                os_ = [line[(n, "overtake_rate")] for n in ("mega-dagger", *experts)]
                better_c = _holds(all(cs[0] < c for c in cs[1:]), *cs)
                better_o = _holds(all(os_[0] > o for o in os_[1:]), *os_)
                self.findings.append(f"Table III, {self.label(track)}: MEGA-DAgger collides less than every expert — {_verdict(better_c)}; "
                                     f"overtakes more than every expert — {_verdict(better_o)}.")

    def _experts_table_authors(self, rows: list[dict], track: str, names: list[str]) -> None:
        """Table III counted the authors' way (``*_authors`` metrics), when the run recorded it."""
        if not any(r["metric"] == "collision_rate_authors" and r["track"] == track for r in rows):
            return
        self.md.append("The same episodes under the **authors' counting** (their scripts: overtakes do not "
                       "end an episode, only wall contacts count as collisions, collision rate clipped to "
                       "1 − overtake rate; the paper's numbers were counted this way):\n")
        self.md.append("| | " + " | ".join(_label(n) for n in names) + " | experts pooled |")
        self.md.append("|---" * (len(names) + 2) + "|")
        for metric, k in (("collision_rate", 0), ("overtake_rate", 2)):
            cells, pooled = [], []
            for n in names:
                v = np.array([r["value"] for r in rows if r["track"] == track and r["method"] == n
                              and r["metric"] == metric + "_authors"])
                pooled += v.tolist() if n.startswith("expert") else []
                p = paper.TABLE_III.get(n)
                ref = f" ({p[k]:.3f} ± {p[k + 1]:.3f})" if p else ""
                cells.append(f"{v.mean():.3f} ± {_std(v)}{ref}" if v.size else "–")
            pv, p = np.array(pooled), paper.TABLE_III["experts-pooled"]
            cells.append((f"{pv.mean():.3f} ± {_std(pv)}" if pv.size else "–") + f" ({p[k]:.3f} ± {p[k + 1]:.3f})")
            self.md.append(f"| {metric.replace('_rate', 's')} | " + " | ".join(cells) + " |")
        self.md.append("")

    def _track_settings_lines(self) -> list[str]:
        """One known-differences bullet per per-track setting recorded in the manifest."""
        seen: dict[tuple[str, str], dict] = {}
        for per_track in (self.manifest.get("track_settings") or {}).values():
            for track, sts in per_track.items():
                for st in sts:
                    seen.setdefault((Path(track).name, st["key"]), st)
        return [f"- **Per-track setting, {track}:** `{key} = {st['value']:g}` (project default "
                f"{st['default']:g}; from {st['source']}): {st['reason'] or 'no reason given'}."
                for (track, key), st in sorted(seen.items())]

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

    def collision_map(self) -> None:
        if "collision-map" not in self.experiments():
            return
        from megadagger.experiments.units import resolve_track

        self.md.append("## Where collisions happen (paper Fig. 7)\n")
        coll = [c for c in self.tables["collisions"] if c["experiment"] == "collision-map"]
        rows = select(self.rows, experiment="collision-map", metric="n")
        for track in sorted({r["track"] for r in rows}):
            t = resolve_track(track)
            fig, ax = plt.subplots(figsize=(7, 5))
            occ = t.map.occupied
            pts = t.map.occupied_cell_centres()
            ax.plot(pts[:, 0], pts[:, 1], ",", color="0.3")
            del occ
            names = sorted({r["method"] for r in rows if r["track"] == track}, key=lambda n: (n.startswith("expert"), n))
            counts = []
            for i, n in enumerate(names):
                xy = np.array([[c["x"], c["y"]] for c in coll if c["track"] == track and c["method"] == n]).reshape(-1, 2)
                marker = "*" if n == "mega-dagger" else "o"
                ax.scatter(xy[:, 0], xy[:, 1], s=40 if marker == "*" else 14, marker=marker, alpha=0.7,
                           color=f"C{i}", label=f"{_label(n)} ({len(xy)})")
                counts.append((n, len(xy)))
            ax.set_aspect("equal")
            ax.legend(fontsize=7, loc="best")
            ax.set_title(f"collision points — {self.label(track)}")
            n_ep = int(rows[0]["value"]) if rows else 0
            self.fig(fig, f"fig7_{_slug(track)}", f"Collision locations over {n_ep} evaluation episodes on "
                     f"{self.label(track)}.")
            where = "same track" if paper.paper_map(track) == "Map 1" else "a different track"
            self.md.append(f"| policy | collisions (ours) | collisions of 200 (paper, Map 1: {where}) |\n|---|---|---|")
            for n, k in counts:
                self.md.append(f"| {_label(n)} | {k} of {n_ep} | {paper.FIG7_COLLISIONS_OF_200.get(n, '–')} |")
            self.md.append("")
            if counts and counts[0][0] == "mega-dagger":
                ok = all(counts[0][1] < k for n, k in counts[1:])
                self.findings.append(f"Fig. 7, {self.label(track)}: MEGA-DAgger collides less often than every expert — {_verdict(ok)}.")

    def sweep(self, experiment: str, pname: str, title: str, best_paper: float) -> None:
        if experiment not in self.experiments():
            return
        self.md.append(f"## {title}\n")
        for track in self._tracks_in_protocol_order(experiment):
            self._sweep_track(experiment, track, pname, title, best_paper)

    def _sweep_track(self, experiment: str, track: str, pname: str, title: str, best_paper: float) -> None:
        """One sweep on one track: rate grids by parameter value × checkpoint, final rates, best value."""
        rows = select(self.rows, experiment=experiment, track=track)
        where = self.label(track)
        method = rows[0]["method"]
        vals = sorted({r["parameter_value"] for r in rows})
        cks = sorted({r["checkpoint"] for r in rows if r["metric"] == "overtake_rate"})
        fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
        finals = {}
        for ax, metric in zip(axes, ("overtake_rate", "collision_rate"), strict=True):
            grid = np.full((len(vals), len(cks)), np.nan)
            for i, v in enumerate(vals):
                c = curve(rows, experiment, method, track, metric, v)
                for j, k in enumerate(cks):
                    if k in c:
                        grid[i, j] = float(np.mean(c[k]))
                finals.setdefault(v, {})[metric] = grid[i, -1]
            im = ax.imshow(grid, aspect="auto", origin="lower", vmin=0, vmax=1,
                           cmap="viridis" if metric == "overtake_rate" else "magma")
            ax.set_xticks(range(len(cks)), [str(k) for k in cks])
            ax.set_yticks(range(len(vals)), [f"{v:g}" for v in vals])
            ax.set_xlabel("training rollouts")
            ax.set_ylabel(pname)
            ax.set_title(metric.replace("_rate", " rate"))
            fig.colorbar(im, ax=ax)
        fig.suptitle(where)
        self.fig(fig, f"{experiment}_{_slug(track)}",
                 f"{title}: rates by {pname} and training rollouts on {where} ({METHOD_LABELS.get(method, method)}).")
        self.md.append(f"| {pname} ({where}) | " + " | ".join(f"{v:g}" for v in vals) + " |")
        self.md.append("|---" * (len(vals) + 1) + "|")
        for metric in ("overtake_rate", "collision_rate"):
            self.md.append(f"| {metric.replace('_rate', 's')} (final) | " + " | ".join(_pct(finals[v][metric]) for v in vals) + " |")
        self.md.append("")
        best = max(vals, key=lambda v: (finals[v]["overtake_rate"], -finals[v]["collision_rate"]))
        self.findings.append(f"{title}, {where}: best {pname} by final overtakes = {best:g} (paper: {best_paper:g}) — "
                             f"{_verdict(_holds(abs(best - best_paper) < 1e-9, *(finals[v][m] for v in vals for m in ('overtake_rate', 'collision_rate'))))}.")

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

    def human_effort(self) -> None:
        """Expert steps, takeovers and context switches per training rollout, every method
        (:mod:`megadagger.experiments.effort`; read from the units' logs)."""
        from megadagger.experiments.effort import effort_lines, effort_rows

        self.md += effort_lines(effort_rows(self.out), lambda m: METHOD_LABELS.get(m, m), self.label)

    def closing(self) -> None:
        self.md.append("## Where we agree, where we differ, and why\n")
        self.md += [f"- {f}" for f in self.findings] or ["- (no comparable experiment in this directory)"]
        self.md += [
            "",
            "Known differences between this reproduction and the paper, which can move the numbers:",
            *track_caveats(sorted({r["track"] for r in self.rows})),
            self._scale_line(),
            "- **Simulator.** Our simulator matches f1tenth_gym's dynamics and LiDAR to 1e-6, but wall collisions use "
            "the exact car footprint instead of upstream's iTTC rule, episodes end at the first overtake, and "
            "ego–opponent contacts count as collisions (the authors counted only wall hits and clipped rates).",
            "- **Experts.** Our imperfect experts follow the authors' construction (P(U) drawn once per "
            "episode, aggressive overtake, steering negated once the opponent is beside the car). We count "
            "only scan returns at least 90° off the heading as 'beside'; with the literal 'half of the scan' "
            "rule every undesired episode crashes at once (docs/experts.md). Expert commands are clipped to "
            "the steering range.",
            "- **The data filter also fires on good driving** where lanes pass within α = 0.42 m of a wall or a "
            "correct pass comes within 0.65 m of the opponent: with the paper's threshold 0 a perfect expert has "
            "σ < 0 in 5 of 20 episodes on twin-straights and 15 of 20 on the paper's General1 (docs/learning.md); "
            "on the paper's maps the per-track settings apply the authors' value, `training.filter_threshold: "
            "-0.1` (listed per track below, where a track ran with it).",
            "- **Algorithm details the paper leaves open** (see docs/learning.md): σ is the minimum of the wall and "
            "opponent CBF conditions with γ = 0.9; conflict groups never overlap; ω uses min–max over the group.",
        ]
        self.md += self._track_settings_lines()
        self.md += self._fidelity_lines()

    def _fidelity_lines(self) -> list[str]:
        """The settings of ``fidelity: authors-code``, when a protocol of this directory used it."""
        from megadagger.experiments.protocol import AUTHORS_CODE

        names = sorted(n for n, p in (self.manifest.get("protocols") or {}).items()
                       if p.get("fidelity", "paper") == "authors-code")
        if not names:
            return []
        sets = ", ".join(f"`{k} = {list(v) if isinstance(v, tuple) else v}`" for k, v in AUTHORS_CODE.items())
        return [f"- **Fidelity `authors-code`** ({', '.join(names)}): the authors' code instead of the paper's "
                f"text wherever they differ: {sets}. These values replace any per-track setting of the same "
                "key listed above (docs/experiments.md cites the authors' code for each)."]

    def _scale_line(self) -> str:
        protos = self.manifest.get("protocols", {})
        if not protos:
            return "- **Scale.** (unknown: no manifest)"
        p = next(iter(protos.values()))
        tr = p["training"]
        return (f"- **Scale.** Profile `{self.manifest.get('profile')}`: {tr['rollouts']} training rollouts, "
                f"{tr['updates_per_round']} gradient updates per {tr['train_every']}, {p['trials']} trial(s), "
                f"{p['evaluation']['rollouts']} evaluation episodes (paper: 1000 rollouts, 1000 updates per "
                "rollout, 5 trials, 100 episodes); rankings can change with scale.")

    def write(self) -> Path:
        self.header()
        self.method_comparison()
        self.training_diagnostics()
        from megadagger.experiments.composition import composition_lines

        self.md += composition_lines(self.out, self.manifest, self.label)
        self.experts_table()
        self.filter_study()
        self.collision_map()
        self.sweep("beta-sweep", "β", "Truncation length β (paper appendix, Fig. 8)", paper.CLAIMS["appendix_best_beta"])
        self.sweep("epsilon-sweep", "ε", "Similarity threshold ε (paper appendix, Figs. 9–10)", paper.CLAIMS["appendix_best_epsilon"])
        self.ablations()
        self.human_effort()
        self.closing()
        text = "\n".join(self.md) + "\n"
        md_path = self.out / "report.md"
        _atomic_text(md_path, text)
        from markdown_it import MarkdownIt

        body = MarkdownIt("commonmark").enable("table").render(text)
        html = ("<!doctype html><html><head><meta charset='utf-8'><title>MEGA-DAgger reproduction report</title>"
                "<style>body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em}"
                "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:3px 6px}"
                "img{max-width:100%}</style></head><body>" + body + "</body></html>")
        _atomic_text(self.out / "report.html", html)
        return md_path


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)


def _fmt_diff(m: float, lo: float, hi: float) -> str:
    """A difference of rates in percentage points with its interval (no interval with one pair)."""
    if not math.isfinite(m):
        return "–"
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return f"{100 * m:+.1f} pp (1 pair)"
    return f"{100 * m:+.1f} pp [{100 * lo:+.1f}, {100 * hi:+.1f}]"


def _std(v: np.ndarray) -> str:
    return f"{v.std(ddof=1):.3f}" if v.size > 1 else "–"


def _label(name: str) -> str:
    if name.startswith("expert-"):
        return f"Expert {name.split('-')[1]}"
    return METHOD_LABELS.get(name, name)


def _rolling_nanmean(y: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over ``window`` points, ignoring NaN (rounds without an update)."""
    valid = ~np.isnan(y)
    sums = np.concatenate([[0.0], np.cumsum(np.where(valid, y, 0.0))])
    counts = np.concatenate([[0], np.cumsum(valid)])
    end = np.arange(1, y.size + 1)
    start = np.maximum(0, end - window)
    n = counts[end] - counts[start]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, (sums[end] - sums[start]) / np.maximum(n, 1), np.nan)


@contextlib.contextmanager
def _quiet_nanmean() -> Iterator[None]:
    """Silence numpy's 'mean of empty slice' warning (all-NaN columns are expected)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=RuntimeWarning)
        yield


def _slug(s: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in Path(s).name)


def refresh_tables(out: Path) -> tuple[int, int] | None:
    """Re-collect the results tables from the finished units, when the units are still there.

    This lets a report show a run that is still going or was interrupted. Returns (finished,
    planned) unit counts, or None when it did not re-collect.
    """
    from megadagger.experiments.protocol import Protocol
    from megadagger.experiments.results import collect_results
    from megadagger.experiments.runner import plan_units

    mpath = out / "manifest.json"
    if not (mpath.exists() and (out / "units").is_dir()):
        return None
    manifest = json.loads(mpath.read_text())
    protocols = [Protocol.from_manifest(p) for p in manifest["protocols"].values()]
    planned = [pu for p in protocols for pu in plan_units(p)]
    from megadagger.experiments.units import unit_dir

    uids = {pu.unit.uid for pu in planned}
    finished = sum((unit_dir(out, u) / "result.json").exists() for u in uids)
    if not finished:
        return None  # nothing of this manifest finished here: keep the saved tables
    collect_results(out, protocols, planned)
    return finished, len(uids)


def write_report(out: str | Path) -> Path:
    """Render ``out/report.md`` and ``out/report.html``; returns the .md path.

    The tables are first re-collected from ``out/units`` if present (so partial runs can be
    reported), otherwise the saved ``results.parquet`` etc. are used as they are.
    """
    out = Path(out)
    counts = refresh_tables(out)
    report = _Report(out)
    if counts and counts[0] < counts[1]:
        report.md.append(f"> **Partial run:** {counts[0]} of {counts[1]} planned units have finished; "
                         "the tables and figures below show only those. Continue it with "
                         "`megadagger reproduce ... --resume` on the same directory.\n")
    return report.write()
