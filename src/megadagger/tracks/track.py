"""``Track``: an occupancy map, a centerline with wall distances, and K lanes (lane 0 = main)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from megadagger.tracks.errors import TrackError
from megadagger.tracks.frenet import progress, unwrap_s
from megadagger.tracks.geometry import offset_closed, resample_closed
from megadagger.tracks.lane import Centerline, Lane
from megadagger.tracks.occupancy import OccupancyMap
from megadagger.tracks.speed_profile import SpeedProfileParams

__all__ = ["LaneParams", "Track", "make_offset_lanes", "wall_clearance"]


@dataclass(frozen=True)
class LaneParams:
    """How lanes are built from a centerline (generated tracks, or imported ones without lane files).

    Attributes:
        n_lanes: number of lanes K (default 2).
        spacing: lane-to-lane distance, m (the paper's lanes: 0.65-0.76 m apart on average).
        min_wall_clearance: every lane point must be at least this far from an occupied cell, m
            (the paper's lanes: >= 0.37 m).
        point_spacing: spacing of the resampled lane points, m.
        smoothing: RMS deviation (m) the periodic smoothing spline may take from the offset points.
    """

    n_lanes: int = 2
    spacing: float = 0.7
    min_wall_clearance: float = 0.37
    point_spacing: float = 0.2
    smoothing: float = 0.02

    def offsets(self) -> np.ndarray:
        """(K,) lateral offsets (m, left positive), lane 0 the leftmost: ``spacing·((K-1)/2 - k)``."""
        k = np.arange(self.n_lanes, dtype=np.float64)
        return self.spacing * ((self.n_lanes - 1) / 2.0 - k)


def wall_clearance(occ: OccupancyMap, xy: np.ndarray) -> np.ndarray:
    """(N,) distance (m) from each world point to the nearest occupied cell centre, via the map's EDT."""
    return occ.distance(xy)


def make_offset_lanes(centerline: Lane, occ: OccupancyMap, params: LaneParams | None = None,
                      speed_params: SpeedProfileParams | None = None, where: str = "track") -> list[Lane]:
    """Lanes as smoothed lateral offsets of the centerline, with speed profiles.

    Each lane is the centerline moved ``params.offsets()[k]`` m along its vertex normals, fitted with
    a periodic smoothing spline and resampled every ``point_spacing`` m, then rotated so its point 0
    is the one nearest the centerline's point 0. Raises :class:`TrackError` when a lane comes closer
    than ``min_wall_clearance`` to a wall.
    """
    p = params or LaneParams()
    if p.n_lanes < 1:
        raise TrackError(f"{where}: n_lanes must be >= 1, got {p.n_lanes}")
    lanes = []
    for k, off in enumerate(p.offsets()):
        xy = resample_closed(offset_closed(centerline.xy, off), p.point_spacing, p.smoothing)
        i0 = int(np.argmin(np.linalg.norm(xy - centerline.xy[0], axis=1)))
        xy = np.roll(xy, -i0, axis=0)
        clearance = wall_clearance(occ, xy)
        j = int(np.argmin(clearance))
        if clearance[j] < p.min_wall_clearance:
            raise TrackError(
                f"{where}: lane {k} (offset {off:+.2f} m) comes {clearance[j]:.3f} m from a wall at "
                f"({xy[j, 0]:.2f}, {xy[j, 1]:.2f}); the minimum is {p.min_wall_clearance} m"
            )
        lanes.append(Lane.from_points(xy, speed_params=speed_params))
    return lanes


@dataclass(eq=False)
class Track:
    """A race track.

    Attributes:
        name: the track's name (built-in name, or the directory/YAML stem it was read from).
        map: occupancy grid (+ cached EDT) in the F1TENTH map convention.
        centerline: closed centerline with ``w_right``/``w_left`` wall distances; the Frenet
            reference of :meth:`frenet`, :attr:`length`, :meth:`unwrap`, :meth:`progress`.
        lanes: K lanes in driving direction, lane 0 the main lane.
        raceline: an optional raceline (e.g. ``traj_race_cl.csv``), not one of the lanes.
        source: the directory or file the track was read from, if any.
    """

    name: str
    map: OccupancyMap
    centerline: Centerline
    lanes: list[Lane]
    raceline: Lane | None = None
    source: Path | None = None
    meta: dict[str, object] = field(default_factory=dict)

    def lane(self, i: int) -> Lane:
        """Lane ``i`` (0 = main). Raises IndexError naming the number of lanes."""
        if not -len(self.lanes) <= i < len(self.lanes):
            raise IndexError(f"track {self.name!r} has {len(self.lanes)} lanes, no lane {i}")
        return self.lanes[i]

    @property
    def n_lanes(self) -> int:
        return len(self.lanes)

    @property
    def length(self) -> float:
        """Centerline lap length, m."""
        return self.centerline.length

    def frenet(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (..., 2) → (s, d) with respect to the centerline (m; d left positive)."""
        return self.centerline.frenet(xy)

    def to_xy(self, s: np.ndarray | float, d: np.ndarray | float = 0.0) -> np.ndarray:
        """Centerline (s, d) → world points (..., 2)."""
        return self.centerline.to_xy(s, d)

    def unwrap(self, s: np.ndarray, axis: int = -1) -> np.ndarray:
        """Unwrap a time series of centerline ``s`` across the start line (period = length)."""
        return unwrap_s(s, self.length, axis=axis)

    def progress(self, s_start: np.ndarray | float, s_now: np.ndarray | float) -> np.ndarray:
        """Forward centerline distance (m) from ``s_start`` to ``s_now``, in (-length/2, length/2]."""
        return progress(s_start, s_now, self.length)

    def start_pose(self, lane: int = 0, s: float = 0.0) -> np.ndarray:
        """(3,) pose ``[x, y, yaw]`` on lane ``lane`` at arc length ``s``, facing the driving direction."""
        ln = self.lane(lane)
        xy = ln.to_xy(s)
        i = int(np.clip(np.searchsorted(ln.s, np.mod(s, ln.length), side="right") - 1, 0, len(ln) - 1))
        return np.array([xy[0], xy[1], ln.heading[i]])

    def summary(self) -> dict[str, float]:
        """Measured figures: lap length (m), mean ``w_left + w_right`` (m), minimum centerline radius
        (m, from the discrete curvature), and per lane its length, speed mean (distance-weighted),
        min and max (m/s) and minimum wall clearance on the occupancy map (m)."""
        kappa = np.abs(self.centerline.curvature)
        out = {
            "length_m": self.length,
            "width_mean_m": float(np.mean(self.centerline.w_left + self.centerline.w_right)),
            "min_radius_m": float(1.0 / kappa.max()) if kappa.max() > 0 else float("inf"),
            "n_lanes": float(self.n_lanes),
        }
        for k, ln in enumerate(self.lanes):
            out[f"lane{k}_length_m"] = ln.length
            out[f"lane{k}_speed_mean"] = float(np.average(ln.speed, weights=ln.seg_len))
            out[f"lane{k}_speed_min"] = float(ln.speed.min())
            out[f"lane{k}_speed_max"] = float(ln.speed.max())
            out[f"lane{k}_min_wall_clearance_m"] = float(wall_clearance(self.map, ln.xy).min())
        return out

