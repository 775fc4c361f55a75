"""The errors raised for bad track input (files, parameters, geometry)."""

from __future__ import annotations

from megadagger.tracks.occupancy import MapError

__all__ = ["TrackError", "TrackMapError", "TrackWarning"]


class TrackError(ValueError):
    """A track file, name or parameter is invalid. The message names the file and the row/problem."""


class TrackMapError(TrackError, MapError):
    """A map problem met while loading a track: both a :class:`TrackError` and a ``MapError``."""


class TrackWarning(UserWarning):
    """An optional part of a track (raceline, lane files) was bad and has been left out."""
