"""Built-in tracks, made by the project's own generator from hand-chosen control points.

They are generated at first use (about half a second each) and cached for the process; the cached
:class:`Track` is shared, and its lane arrays are read-only. ``load_track`` also reads F1TENTH
directories and map YAMLs.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np

from megadagger.tracks.errors import TrackError
from megadagger.tracks.generator import GeneratorParams, generate_track
from megadagger.tracks.track import Track

__all__ = ["BUILTIN_SHAPES", "DEFAULT_TRACK", "builtin_names", "load_track"]

# Control points (any scale: the generator rescales the spline to ``length``), counter-clockwise.
BUILTIN_SHAPES: dict[str, tuple[tuple[float, float], ...]] = {
    # Map-1 character: two long straights (bottom, and the diagonal back-straight), a tight
    # left-right kink at the top and hairpin-like ends.
    "twin-straights": (
        (0, 0), (15, -3), (30, -6), (38, -5), (40, 0), (36, 4), (29, 7.5), (22, 11), (18, 14),
        (14, 18), (8, 17), (6, 12), (2, 10), (-3, 10), (-6, 6), (-5, 2),
    ),
    # Map-2 character: a long bottom straight, a tight narrow hairpin loop at the top between two
    # shorter straights.
    "hairpin-loop": (
        (0, 0), (16, 0), (32, 0), (38, 3), (37, 8), (30, 9), (24, 10), (20, 13), (20, 19),
        (16, 22), (12, 19), (12, 13), (8, 10), (1, 10), (-4, 7), (-5, 3),
    ),
}
BUILTIN_LENGTH_M = 160.0
DEFAULT_TRACK = "twin-straights"


def builtin_names() -> list[str]:
    """Names of the built-in tracks, the default first."""
    return [DEFAULT_TRACK] + [n for n in BUILTIN_SHAPES if n != DEFAULT_TRACK]


def builtin_params() -> GeneratorParams:
    """Generator parameters of the built-in tracks (160 m, 3 m wide, radius >= 2 m, ccw)."""
    return GeneratorParams(length=BUILTIN_LENGTH_M)


def make_builtin(name: str) -> Track:
    """Generate built-in track ``name`` afresh (no cache)."""
    if name not in BUILTIN_SHAPES:
        raise TrackError(f"unknown built-in track {name!r}; built-in tracks: {', '.join(builtin_names())}")
    return generate_track(name=name, params=builtin_params(), control_points=np.asarray(BUILTIN_SHAPES[name], dtype=float))


@cache
def _cached_builtin(name: str) -> Track:
    return make_builtin(name)


def load_track(name_or_path: str | Path) -> Track:
    """A built-in track by name, or a track in F1TENTH form (directory or map YAML path).

    Raises :class:`TrackError` for an unknown name / missing path or bad files.
    """
    if isinstance(name_or_path, str) and name_or_path in BUILTIN_SHAPES:
        return _cached_builtin(name_or_path)
    path = Path(name_or_path)
    if not path.exists():
        raise TrackError(f"{name_or_path}: not a built-in track ({', '.join(builtin_names())}) "
                         "nor an existing track directory or map YAML")
    from megadagger.tracks.io import load_f1tenth

    return load_f1tenth(path)
