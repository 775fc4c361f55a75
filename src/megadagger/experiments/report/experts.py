"""MEGA-DAgger against its experts (paper Table III)."""

from __future__ import annotations

import numpy as np

from megadagger.experiments import paper
from megadagger.experiments.report._base import ReportBase
from megadagger.experiments.report._format import _holds, _label, _std, _verdict
from megadagger.experiments.results import select


class ExpertsTable(ReportBase):
    """Table III: mean and spread of the experts' and MEGA-DAgger's rates."""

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
