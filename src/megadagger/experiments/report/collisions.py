"""Where collisions happen (paper Fig. 7)."""

from __future__ import annotations

import numpy as np

from megadagger.experiments import paper
from megadagger.experiments.report._base import ReportBase
from megadagger.experiments.report._format import _label, _slug, _verdict, plt
from megadagger.experiments.results import select


class CollisionMap(ReportBase):
    """Fig. 7: collision locations of MEGA-DAgger and its experts."""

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
