"""The report's verdicts against the paper's claims, as plain functions of the tables."""

from __future__ import annotations

import math

from megadagger.experiments import paper
from megadagger.experiments.report._format import (
    METHOD_LABELS,
    PAPER_ORDER,
    SUMMARIES,
    _pct,
    _verdict,
)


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
