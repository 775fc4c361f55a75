"""The paper's numbers, for side-by-side reports.

Source: Sun, Yang, Zhou, Liu, Mangharam, "MEGA-DAgger: Imitation Learning with Multiple
Imperfect Experts" — Table II (removal ratios), Table III (MEGA-DAgger vs experts), Fig. 7
(collision counts) — and the authors' published evaluation data behind Fig. 6 (overtake /
collision rate per 100 training rollouts, mean of 5 trials). The authors clipped their rates so
that overtake + collision <= 1 and counted only ego–wall collisions; no DAgger/BC data were
published.
"""

from __future__ import annotations

import functools
from pathlib import Path, PurePath

CITATION = "Sun et al., MEGA-DAgger (paper / authors' published data)"

TABLE_II_REMOVAL_RATIO = {0.1: 0.22, 0.2: 0.25, 0.3: 0.28, 0.4: 0.32, 0.5: 0.34, 0.6: 0.38,
                          0.7: 0.49, 0.8: 0.57, 0.9: 0.69, 1.0: 0.82}

# name -> (collision mean, collision std, overtake mean, overtake std)
TABLE_III = {
    "mega-dagger": (0.212, 0.019, 0.781, 0.016),
    "expert-1": (0.340, 0.025, 0.657, 0.027),
    "expert-2": (0.401, 0.033, 0.594, 0.036),
    "expert-3": (0.291, 0.025, 0.706, 0.022),
    "expert-4": (0.392, 0.028, 0.605, 0.024),
    "expert-5": (0.317, 0.032, 0.681, 0.030),
    "experts-pooled": (0.348, 0.051, 0.649, 0.051),
}

FIG7_COLLISIONS_OF_200 = {"mega-dagger": 40, "expert-1": 71, "expert-2": 79, "expert-3": 51,
                          "expert-4": 79, "expert-5": 63}

FIG6_ROLLOUTS = (100, 200, 300, 400, 500, 600, 700, 800, 900, 1000)
# map -> method -> list of (overtake, collision) per FIG6_ROLLOUTS
FIG6 = {
    "Map 1": {
        "mega-dagger": [(.36, .63), (.55, .45), (.60, .40), (.59, .41), (.57, .43), (.57, .43),
                        (.56, .44), (.55, .44), (.55, .45), (.52, .48)],
        "hg-dagger-filter": [(.26, .74), (.35, .65), (.41, .59), (.45, .55), (.45, .55), (.45, .55),
                             (.43, .57), (.41, .59), (.40, .59), (.38, .61)],
        "hg-dagger": [(.09, .91), (.14, .86), (.16, .84), (.15, .84), (.14, .86), (.15, .85),
                      (.12, .88), (.13, .86), (.15, .85), (.14, .86)],
    },
    "Map 2": {
        "mega-dagger": [(.42, .57), (.63, .37), (.71, .29), (.70, .30), (.68, .32), (.64, .36),
                        (.63, .36), (.63, .37), (.59, .41), (.58, .42)],
        "hg-dagger-filter": [(.30, .70), (.43, .57), (.47, .53), (.54, .46), (.56, .44), (.51, .49),
                             (.47, .53), (.48, .52), (.46, .53), (.44, .55)],
        "hg-dagger": [(.12, .87), (.15, .85), (.17, .82), (.17, .83), (.16, .84), (.17, .83),
                      (.16, .83), (.15, .84), (.15, .84), (.15, .85)],
    },
}

CLAIMS = {
    "fig6_mega_minus_hg": 0.45,  # about 45 percentage points better than HG-DAgger
    "fig6_mega_minus_filter": 0.15,  # about 15 points better than HG-DAgger + filter
    "fig5_filter_beats_truncation": "HG-DAgger + filter beats random truncation for every P(U)",
    "appendix_best_beta": 70,
    "appendix_best_epsilon": 0.95,
}


# ------------------------------------------------------------------ the paper's own maps
# The paper's two maps: Map 1 is f1tenth_gym's example map (``General1``), Map 2 the authors' ``map0``.
def _paper_maps() -> dict[str, dict[str, object]]:
    from megadagger.tracks.settings import known_tracks

    return {k.paper_map: {"names": k.names, "source": k.origin} for k in known_tracks() if k.paper_map}


# "Map 1" / "Map 2" -> names results use for it and where users get it; one definition, shared with
# the per-track settings: megadagger/tracks/known/*.yaml
PAPER_MAPS: dict[str, dict[str, object]] = _paper_maps()


def _track_stem(track: str) -> str:
    """The name a track string points at: a built-in name, a directory's name or a map YAML's stem."""
    p = PurePath(str(track).replace("\\", "/"))
    if p.suffix.lower() in (".yaml", ".yml"):
        stem = p.stem
        return stem[: -len("_map")] if stem.endswith("_map") and len(stem) > 4 else stem
    return p.name or str(track)


@functools.lru_cache(maxsize=64)
def _paper_map_by_content(track: str) -> str | None | bool:
    """The paper map an F1TENTH track on disk is (by its lane 0, as the per-track settings decide),
    None when it is another track, False when its files are absent or unreadable."""
    p = Path(track)
    if not p.exists():
        return False
    try:
        from megadagger.tracks import load_track
        from megadagger.tracks.settings import known_track

        k = known_track(load_track(p))
    except Exception:  # noqa: BLE001 - an unreadable track is judged by its name
        return False
    return k.paper_map if k is not None else None


def paper_map(track: str) -> str | None:
    """``"Map 1"`` / ``"Map 2"`` when ``track`` (a name or path, as stored in the results) is one of the
    paper's maps, else None.

    When the track's files are present, their content decides, exactly as for the per-track
    settings (lane 0, :func:`megadagger.tracks.settings.known_track`): a renamed copy is the map,
    an unrelated directory called ``General1`` is not. Without the files (a report rendered on
    another machine) the name decides: ``General1`` or ``example_map`` is Map 1, ``map0`` Map 2 (a
    directory's name, or a map YAML's stem without ``_map``).
    """
    by_content = _paper_map_by_content(str(track))
    if by_content is not False:
        return by_content  # type: ignore[return-value]
    stem = _track_stem(track)
    for label, info in PAPER_MAPS.items():
        if stem in info["names"]:  # type: ignore[operator]
            return label
    return None


def track_label(track: str) -> str:
    """How reports name a track: its name (not a filesystem path), with the paper's map it is, if any.

    ``"twin-straights"`` -> ``"twin-straights"``; ``"../tracks/General1"`` -> ``"General1 (Map 1)"``;
    ``"/data/my_track/my_track_map.yaml"`` -> ``"my_track"``.
    """
    stem = _track_stem(track)
    pm = paper_map(track)
    return f"{stem} ({pm})" if pm else stem


def track_labels(tracks: list[str]) -> dict[str, str]:
    """:func:`track_label` for each track, made unique: tracks that would share a label get their
    parent folder's name in front (``a/General1`` and ``b/General1`` -> ``a/General1``, ``b/General1``)."""
    labels = {t: track_label(t) for t in tracks}
    seen: dict[str, list[str]] = {}
    for t, lab in labels.items():
        seen.setdefault(lab, []).append(t)
    for lab, group in seen.items():
        if len(group) > 1:
            for t in group:
                parent = PurePath(str(t).replace("\\", "/")).parent.name
                labels[t] = f"{parent}/{lab}" if parent else str(t)
    return labels


def fig6_reference(map_label: str, method: str) -> dict[int, tuple[float, float]]:
    """The authors' published Fig. 6 curve: training rollouts -> (overtake, collision); {} if none."""
    ref = FIG6.get(map_label, {}).get(method)
    return dict(zip(FIG6_ROLLOUTS, ref, strict=True)) if ref else {}
