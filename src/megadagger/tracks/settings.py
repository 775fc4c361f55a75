"""Per-track settings: values that a track needs and the paper leaves open (e.g. the data filter's
threshold on the paper's maps), applied whenever the track is used and always reported.

Where they come from, later sources overriding earlier ones key by key:

1. **known tracks** shipped with the package (``megadagger/tracks/known/*.yaml``): the paper's
   Map 1 (``General1``) and Map 2 (``map0``), recognised by the *content* of their lane 0 (a
   fingerprint of its points, :func:`lane_fingerprint`), not by their name or path, so a renamed
   copy is recognised and an unrelated directory called ``General1`` is not;
2. a **settings file beside the track**: ``megadagger-track.yaml`` in the track's directory;
3. a **protocol's** ``track_settings`` block (``{track name: {key: value}}``), see
   :mod:`megadagger.experiments.protocol`.

File format (both 1 and 2)::

    settings:
      training.filter_threshold:
        value: -0.1
        reason: "lanes come within 0.37 m of the wall; the authors' value"

Only the keys in :data:`SETTING_KEYS` may be set; a bad key or value raises :class:`TrackError`
naming the file and the key.
"""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from megadagger.tracks.errors import TrackError

__all__ = ["SETTINGS_FILE", "SETTING_KEYS", "KnownTrack", "TrackSetting", "known_track",
           "known_track_settings", "known_tracks", "lane_fingerprint", "parse_settings",
           "track_settings"]

SETTINGS_FILE = "megadagger-track.yaml"

# key -> (type, the project's default). Defaults are the paper's text where it has a value.
SETTING_KEYS: dict[str, tuple[type, Any]] = {
    "training.filter_threshold": (float, 0.0),
    "training.filter_beta": (int, 70),
    "training.epsilon": (float, 0.95),
    "experts.min_lookahead": (float, 0.5),
    "experts.slowdown_buffer": (int, 10),
    "experts.beside_min_angle": (float, float(np.pi / 2)),
}


@dataclass(frozen=True)
class TrackSetting:
    """One per-track value: ``key`` (dotted protocol key), ``value``, the project's ``default``,
    ``reason`` (why the track needs it) and ``source`` (where it was read)."""

    key: str
    value: Any
    default: Any
    reason: str
    source: str

    def to_json(self) -> dict[str, Any]:
        return {"key": self.key, "value": self.value, "default": self.default, "reason": self.reason,
                "source": self.source}


def lane_fingerprint(track) -> str:
    """16 hex digits identifying a track by its lane 0 points (rounded to 1 mm)."""
    xy = np.round(np.asarray(track.lane(0).xy, dtype=np.float64), 3) + 0.0  # +0.0: no negative zeros
    return hashlib.sha256(np.ascontiguousarray(xy).tobytes()).hexdigest()[:16]


def _coerce(key: str, value: Any, source: str) -> Any:
    if key not in SETTING_KEYS:
        raise TrackError(f"{source}: unknown per-track setting {key!r}; allowed: {', '.join(SETTING_KEYS)}")
    typ = SETTING_KEYS[key][0]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TrackError(f"{source}: {key}: expected a number, got {value!r}")
    if typ is int:
        if value != int(value) or value < 0:
            raise TrackError(f"{source}: {key}: expected a whole number >= 0, got {value!r}")
        return int(value)
    if not np.isfinite(value):
        raise TrackError(f"{source}: {key}: expected a finite number, got {value!r}")
    return float(value)


def parse_settings(raw: Any, source: str) -> dict[str, TrackSetting]:
    """Validate a settings mapping (``{"settings": {key: {value, reason}}}``); keyed by setting key."""
    if not isinstance(raw, dict) or not isinstance(raw.get("settings", {}), dict):
        raise TrackError(f"{source}: expected a mapping with a 'settings' mapping of key -> {{value, reason}}")
    extra = set(raw) - {"settings", "match", "description", "paper_map", "names", "origin"}
    if extra:
        raise TrackError(f"{source}: unknown top-level field(s) {sorted(extra)}; expected 'settings'")
    out: dict[str, TrackSetting] = {}
    for key, entry in (raw.get("settings") or {}).items():
        if isinstance(entry, dict):
            if "value" not in entry:
                raise TrackError(f"{source}: {key}: missing 'value'")
            bad = set(entry) - {"value", "reason"}
            if bad:
                raise TrackError(f"{source}: {key}: unknown field(s) {sorted(bad)}; expected value, reason")
            value, reason = entry["value"], str(entry.get("reason", ""))
        else:
            value, reason = entry, ""
        out[key] = TrackSetting(key, _coerce(key, value, source), SETTING_KEYS[key][1], reason, source)
    return out


@dataclass(frozen=True)
class KnownTrack:
    """A track shipped in ``megadagger/tracks/known/``: the paper's maps.

    ``paper_map`` is how the paper calls it (``"Map 1"``), ``names`` the names results use for it
    when its files are absent, ``origin`` where users get it, ``fingerprints`` the
    :func:`lane_fingerprint` values that identify it, ``raw`` the file's mapping.
    """

    name: str
    paper_map: str | None
    names: tuple[str, ...]
    origin: str
    fingerprints: tuple[str, ...]
    raw: dict[str, Any]

    @property
    def source(self) -> str:
        return f"built-in settings for the paper's {self.name}"


@functools.lru_cache(maxsize=1)
def known_tracks() -> tuple[KnownTrack, ...]:
    """Every known track, read once from the package's ``tracks/known/*.yaml``."""
    items = []
    for f in sorted(resources.files("megadagger.tracks").joinpath("known").iterdir(), key=lambda p: p.name):
        if f.name.endswith(".yaml"):
            raw = yaml.safe_load(f.read_text())
            items.append(KnownTrack(
                name=f.name[:-5], paper_map=raw.get("paper_map"),
                names=tuple(str(n) for n in raw.get("names", [f.name[:-5]])),
                origin=str(raw.get("origin", "")),
                fingerprints=tuple(str(x) for x in (raw.get("match") or {}).get("lane_fingerprint", [])),
                raw=raw))
    return tuple(items)


def known_track(track) -> KnownTrack | None:
    """The known track whose lane 0 ``track`` has (:func:`lane_fingerprint`), else None."""
    fp = lane_fingerprint(track)
    return next((k for k in known_tracks() if fp in k.fingerprints), None)


def known_track_settings(track) -> dict[str, TrackSetting]:
    """The shipped settings of a known track (matched by :func:`lane_fingerprint`), else ``{}``."""
    k = known_track(track)
    return parse_settings(k.raw, k.source) if k is not None else {}


def _file_settings(track) -> dict[str, TrackSetting]:
    src = getattr(track, "source", None)
    if src is None:
        return {}
    src = Path(src)
    f = (src if src.is_dir() else src.parent) / SETTINGS_FILE
    if not f.is_file():
        return {}
    try:
        raw = yaml.safe_load(f.read_text())
    except yaml.YAMLError as exc:
        raise TrackError(f"{f}: not valid YAML ({exc})") from None
    return parse_settings(raw, str(f))


def track_settings(track, overrides: dict[str, Any] | None = None,
                   override_source: str = "protocol track_settings") -> dict[str, TrackSetting]:
    """Every per-track setting of ``track``: known-track values, then the settings file beside it,
    then ``overrides`` (``{key: value}`` or ``{key: {value, reason}}``), later ones winning."""
    out = dict(known_track_settings(track))
    out.update(_file_settings(track))
    if overrides:
        out.update(parse_settings({"settings": dict(overrides)}, override_source))
    return out
