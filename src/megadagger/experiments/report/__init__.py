"""``megadagger report DIR``: figures and tables of a results directory, beside the paper's numbers.

Reads only the saved tables (``results.parquet``, ``runs.parquet``, ``collisions.parquet``,
``manifest.json``), so a report can be re-rendered anywhere. Writes ``DIR/report.md``,
``DIR/report.html`` and ``DIR/figures/*.png``. Every comparison states plainly whether our
result agrees with the paper's claim, and the report ends with the differences we know of that
can explain disagreements.
"""

from __future__ import annotations

import json
from pathlib import Path

from megadagger.experiments import paper
from megadagger.experiments.report._format import (
    METHOD_LABELS,
    PAPER_ORDER,
    SUMMARIES,
    _atomic_text,
)

# re-exported for the tests of the formatting helpers
from megadagger.experiments.report._format import _holds as _holds
from megadagger.experiments.report._format import _rolling_nanmean as _rolling_nanmean
from megadagger.experiments.report._format import _verdict as _verdict
from megadagger.experiments.report.ablations import Ablations
from megadagger.experiments.report.closing import Closing
from megadagger.experiments.report.collisions import CollisionMap
from megadagger.experiments.report.diagnostics import TrainingDiagnostics
from megadagger.experiments.report.effort import HumanEffort
from megadagger.experiments.report.experts import ExpertsTable
from megadagger.experiments.report.filter_study import FilterStudy
from megadagger.experiments.report.method_comparison import MethodComparison
from megadagger.experiments.report.sweeps import Sweeps
from megadagger.experiments.report.verdicts import (
    fig6_findings,
    fig6_verdicts,
    order_agrees,
    track_caveats,
)

__all__ = ["METHOD_LABELS", "PAPER_ORDER", "SUMMARIES", "fig6_findings", "fig6_verdicts", "order_agrees", "track_caveats",
           "write_report"]


class _Report(MethodComparison, TrainingDiagnostics, ExpertsTable, FilterStudy, CollisionMap, Sweeps, Ablations,
              HumanEffort, Closing):
    """The whole report: every section mixin, rendered in the order of :meth:`write`."""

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
            f"{', '.join(commits)}; CPU: {self.cpus}.\n",
            f"Paper numbers are cited from {paper.CITATION}. Rates are fractions of evaluation "
            "episodes; an episode ends at the first overtake, collision (wall or opponent) or the "
            "8 s limit, so our overtake + collision + timeout = 1 (the authors clipped their rates "
            "and counted only wall collisions).\n",
        ]
        self.md += partial


    def write(self) -> Path:
        self.header()
        for experiment in self.comparison_experiments():  # each with its own training diagnostics
            self._comparison_section(experiment)
            self._training_diagnostics(experiment)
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
