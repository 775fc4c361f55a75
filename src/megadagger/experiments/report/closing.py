"""The closing section: findings, known differences, per-track settings and fidelity."""

from __future__ import annotations

from pathlib import Path

from megadagger.experiments.report._base import ReportBase
from megadagger.experiments.report.verdicts import track_caveats


class Closing(ReportBase):
    """Where we agree, where we differ, and why."""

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

