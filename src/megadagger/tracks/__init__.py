"""Tracks: occupancy maps, centerlines, lanes with speed profiles, the Frenet frame, generation and F1TENTH I/O."""

from megadagger.tracks.occupancy import MapError, OccupancyMap

__all__ = ["MapError", "OccupancyMap"]
