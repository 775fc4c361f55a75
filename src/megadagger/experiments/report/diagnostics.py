"""Training diagnostics of the method comparison: loss, data kept, expert share, checkpoint swing."""

from __future__ import annotations

import math

import numpy as np

from megadagger.experiments.report._base import ReportBase
from megadagger.experiments.report._format import (
    COLORS,
    METHOD_LABELS,
    _pct,
    _quiet_nanmean,
    _rolling_nanmean,
    _slug,
    plt,
)


class TrainingDiagnostics(ReportBase):
    """Per-rollout training records of the method comparison."""

    def training_diagnostics(self) -> None:
        """Per-rollout training records of every method comparison: loss, data and expert share."""
        for experiment in self.comparison_experiments():
            self._training_diagnostics(experiment)

    def _training_diagnostics(self, experiment: str) -> None:
        """One experiment's training records (the paper's ``method-comparison`` keeps its title and names)."""
        rows = [r for r in self.tables.get("training", []) if r["experiment"] == experiment]
        if not rows:
            return
        fig6 = experiment == "method-comparison"
        self.md.append("### Training diagnostics\n" if fig6 else f"### Training diagnostics ({experiment})\n")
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
            self.fig(fig, f"training_{_slug(track)}" if fig6 else f"training_{_slug(experiment)}_{_slug(track)}",
                     f"Training on {self.label(track)}{'' if fig6 else f' ({experiment})'}, mean over trials (number of trials in "
                     "the legend): the mean minibatch loss of the update after each rollout, the training-set size, and "
                     "how much of each rollout the expert drove.")
        self.md.append("| track | method | trials | loss, first / last tenth of training | samples kept at the end "
                       "| expert share, last tenth | stored labels rewritten per rollout, first / last tenth "
                       "| overtake swing between checkpoints: observed / evaluation noise |")
        self.md.append("|---|---|---|---|---|---|---|---|")
        for track, m, nt, l0, l1, size, share, rw0, rw1 in summary:
            obs_swing, noise_swing = self._checkpoint_swing(track, m, experiment)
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

    def _checkpoint_swing(self, track: str, method: str, experiment: str = "method-comparison") -> tuple[float, float]:
        """Mean |Δ overtake rate| between consecutive checkpoints of a trial, and its noise-only value."""
        rows = [r for r in self.rows if r["experiment"] == experiment and r["track"] == track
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
