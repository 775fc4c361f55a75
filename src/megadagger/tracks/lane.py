"""Lanes: closed paths with arc length, heading, curvature and a speed profile, and their Frenet frame."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from megadagger.tracks.frenet import PolylineFrenet
from megadagger.tracks.geometry import closed_segments, vertex_curvature, vertex_heading
from megadagger.tracks.speed_profile import SpeedProfileParams, speed_profile

__all__ = ["Centerline", "Lane"]


def _readonly(a: np.ndarray, dtype: type = np.float64) -> np.ndarray:
    a = np.array(a, dtype=dtype, copy=True)
    a.flags.writeable = False
    return a


@dataclass(eq=False)
class Lane:
    """A closed path in driving order; points are not repeated at the end.

    Attributes:
        xy: (M, 2) float64 world metres.
        s: (M,) arc length of each point from point 0 (``s[0] = 0``), m.
        heading: (M,) ENU heading (rad) of the segment leaving each point, derived from the points.
        curvature: (M,) 1/m, left turn positive, derived from the points.
        speed: (M,) speed profile, m/s.
        length: closed-loop length (``s[-1]`` plus the closing segment), m.

    Arrays are read-only: lanes may be shared between cars, environments and cached tracks.
    Build lanes with :meth:`from_points`.
    """

    xy: np.ndarray
    s: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray
    speed: np.ndarray
    length: float
    _frenet: PolylineFrenet | None = field(default=None, init=False, repr=False)
    _tree: cKDTree | None = field(default=None, init=False, repr=False)

    @classmethod
    def from_points(cls, xy: np.ndarray, speed: np.ndarray | None = None,
                    speed_params: SpeedProfileParams | None = None) -> Lane:
        """A lane through ``xy`` (M, 2); ``speed`` (M,) m/s, or computed by :func:`speed_profile`."""
        xy = np.asarray(xy, dtype=np.float64)
        _, ln = closed_segments(xy)
        s = np.concatenate([[0.0], np.cumsum(ln[:-1])])
        kappa = vertex_curvature(xy)
        if speed is None:
            speed = speed_profile(kappa, ln, speed_params)
        return cls(xy=_readonly(xy), s=_readonly(s), heading=_readonly(vertex_heading(xy)),
                   curvature=_readonly(kappa), speed=_readonly(speed), length=float(ln.sum()))

    def __len__(self) -> int:
        return int(self.xy.shape[0])

    @property
    def seg_len(self) -> np.ndarray:
        """(M,) length of the segment leaving each point (the last one closes the loop), m."""
        return closed_segments(self.xy)[1]

    @property
    def projector(self) -> PolylineFrenet:
        """The (lazily built, cached) :class:`PolylineFrenet` of this lane."""
        if self._frenet is None:
            self._frenet = PolylineFrenet(self.xy)
        return self._frenet

    def frenet(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (..., 2) → (s in [0, length), d left-positive), each (...), metres.

        Exact orthogonal projection onto the nearest segment of the closed polyline.
        """
        s, d, _ = self.projector.project(xy)
        return s, d

    def to_xy(self, s: np.ndarray | float, d: np.ndarray | float = 0.0) -> np.ndarray:
        """(s, d) → world points (..., 2); ``s`` is taken modulo the length."""
        return self.projector.to_xy(s, d)

    def nearest_index(self, xy: np.ndarray) -> np.ndarray:
        """Index (int64, shape (...)) of the lane point nearest to each world point (..., 2)."""
        if self._tree is None:
            self._tree = cKDTree(self.xy)
        xy = np.asarray(xy, dtype=np.float64)
        _, i = self._tree.query(xy.reshape(-1, 2))
        return np.asarray(i, dtype=np.int64).reshape(xy.shape[:-1])

    def speed_at(self, s: np.ndarray | float) -> np.ndarray:
        """Speed profile (m/s) linearly interpolated at arc length ``s`` (modulo length)."""
        sp = np.concatenate([self.s, [self.length]])
        vp = np.concatenate([self.speed, self.speed[:1]])
        return np.interp(np.mod(np.asarray(s, dtype=np.float64), self.length), sp, vp)


@dataclass(eq=False)
class Centerline(Lane):
    """The track's centerline: a :class:`Lane` plus distances to the walls.

    Attributes:
        w_right: (M,) distance from each point to the right wall, m.
        w_left: (M,) distance from each point to the left wall, m.
    """

    w_right: np.ndarray = field(default_factory=lambda: np.zeros(0))
    w_left: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @classmethod
    def from_points_and_widths(cls, xy: np.ndarray, w_right: np.ndarray, w_left: np.ndarray,
                               speed_params: SpeedProfileParams | None = None) -> Centerline:
        """A centerline through ``xy`` (M, 2) with wall distances (M,) m; speed from the profile model."""
        lane = Lane.from_points(xy, speed_params=speed_params)
        return cls(xy=lane.xy, s=lane.s, heading=lane.heading, curvature=lane.curvature,
                   speed=lane.speed, length=lane.length, w_right=_readonly(w_right),
                   w_left=_readonly(w_left))
