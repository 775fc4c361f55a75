"""Tracks: occupancy maps, centerlines, lanes with speed profiles, the Frenet frame, generation and F1TENTH I/O."""

from megadagger.tracks.builtin import DEFAULT_TRACK, builtin_names, load_track
from megadagger.tracks.errors import TrackError, TrackMapError, TrackWarning
from megadagger.tracks.frenet import PolylineFrenet, progress, unwrap_s
from megadagger.tracks.generator import GeneratorParams, generate_track
from megadagger.tracks.io import export_track, load_f1tenth
from megadagger.tracks.lane import Centerline, Lane
from megadagger.tracks.occupancy import MapError, OccupancyMap
from megadagger.tracks.speed_profile import SpeedProfileParams, speed_profile
from megadagger.tracks.track import LaneParams, Track

__all__ = [
    "DEFAULT_TRACK",
    "Centerline",
    "GeneratorParams",
    "Lane",
    "LaneParams",
    "MapError",
    "OccupancyMap",
    "PolylineFrenet",
    "SpeedProfileParams",
    "Track",
    "TrackError",
    "TrackMapError",
    "TrackWarning",
    "builtin_names",
    "export_track",
    "generate_track",
    "load_f1tenth",
    "load_track",
    "progress",
    "speed_profile",
    "unwrap_s",
]
