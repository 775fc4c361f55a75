"""Parameter sweeps of the paper's appendix (β, Fig. 8; ε, Figs. 9–10)."""

from __future__ import annotations

import numpy as np

from megadagger.experiments.report._base import ReportBase
from megadagger.experiments.report._format import METHOD_LABELS, _holds, _pct, _slug, _verdict, plt
from megadagger.experiments.results import curve, select


class Sweeps(ReportBase):
    """One heat map and table per sweep and track, with the best value against the paper's."""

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
