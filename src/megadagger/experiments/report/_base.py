"""The state every section of the report reads and appends to."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

from megadagger.experiments import paper
from megadagger.experiments.report._format import plt
from megadagger.experiments.results import load_results, select


def _cpu(run: dict) -> str:
    model = run.get("cpu_model") or "not recorded"
    plat = run.get("numerics_platform")
    return f"{model} [{plat}]" if plat else model


def cpu_summary(runs: list[dict]) -> str:
    """The CPU models that made the units of ``runs`` (the runs table), most units first, e.g.
    ``"AMD EPYC (20 units), Intel(R) Xeon(R) Processor (5 units)"``, each with its numerics
    platform where the unit recorded one (``"AMD EPYC [AuthenticAMD-AVX512-mkl]"``: one model
    name covers AVX2 and AVX-512 machines, whose numbers differ); units made before the model
    was recorded are counted as "not recorded" (the result folder's README names it)."""
    counts = Counter(_cpu(r) for r in runs)
    if not counts:
        return "none (no units)"
    if len(counts) == 1:
        return next(iter(counts))
    ranked = sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))
    return ", ".join(f"{k} ({n} unit{'s' if n != 1 else ''})" for k, n in ranked)


class ReportBase:
    """A results directory being rendered: its tables, manifest, the markdown so far and the findings.

    Every section is a mixin of this class (one module each); ``md`` collects the markdown lines and
    ``findings`` the one-line verdicts that the closing section lists.
    """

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
        self.cpus = cpu_summary(self.tables["runs"])

    def label(self, track: str) -> str:
        """The track's name in tables, figures and findings (never a filesystem path)."""
        return self.labels.get(track) or paper.track_label(track)

    def fig(self, fig, name: str, caption: str) -> None:
        """Save ``fig`` as ``figures/<name>.png`` and add it with its caption; the CPU model(s)
        that made the units go into the image (a footer) and after the caption, since results
        can differ in the last bits between CPU kinds."""
        path = self.fig_dir / f"{name}.png"
        from megadagger.io.figures import save_figure

        fig.text(0.99, 0.0, f"CPU: {self.cpus}", ha="right", va="top", fontsize=6, color="0.35")
        save_figure(fig, path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        self.md.append(f"![{caption}](figures/{name}.png)\n\n*{caption}* CPU: {self.cpus}.\n")

    def _tracks_in_protocol_order(self, experiment: str) -> list[str]:
        """The experiment's tracks in the order its protocol lists them (else sorted)."""
        from megadagger.tracks import DEFAULT_TRACK

        have = {r["track"] for r in select(self.rows, experiment=experiment)}
        listed = self.manifest.get("protocols", {}).get(experiment, {}).get("tracks", [])
        order = [DEFAULT_TRACK if t == "default" else t for t in listed]
        return [t for t in order if t in have] + sorted(have - set(order))

    def experiments(self) -> list[str]:
        return sorted({r["experiment"] for r in self.rows})

    def comparison_experiments(self) -> list[str]:
        """The experiments of kind ``method-comparison`` with results: ``"method-comparison"``
        (the paper's Fig. 6) first, then the others in the manifest's order."""
        from megadagger.experiments.results import comparison_experiments

        return comparison_experiments(self.rows, self.manifest)
