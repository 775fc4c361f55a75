"""Geometry of closed polylines (points not repeated at the end), in metres.

All functions take ``xy`` of shape (N, 2), float64 world metres, listed in driving order; the
closing segment runs from ``xy[-1]`` back to ``xy[0]``.
"""

from __future__ import annotations

import numba
import numpy as np
from scipy.interpolate import splev, splprep

__all__ = [
    "closed_segments",
    "cumulative_arc_length",
    "find_self_intersection",
    "offset_closed",
    "resample_closed",
    "signed_area",
    "vertex_curvature",
    "vertex_heading",
    "vertex_normals",
]


def closed_segments(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Segment vectors (N, 2) from point i to point i+1 (wrapping) and their lengths (N,) in m."""
    xy = np.asarray(xy, dtype=np.float64)
    seg = np.roll(xy, -1, axis=0) - xy
    return seg, np.hypot(seg[:, 0], seg[:, 1])


def cumulative_arc_length(xy: np.ndarray) -> tuple[np.ndarray, float]:
    """Arc length of each point from point 0, ``s`` (N,) with ``s[0] = 0``, and the closed length (m)."""
    _, ln = closed_segments(xy)
    s = np.concatenate([[0.0], np.cumsum(ln[:-1])])
    return s, float(ln.sum())


def vertex_heading(xy: np.ndarray) -> np.ndarray:
    """(N,) ENU heading in rad of the segment leaving each point (``atan2`` of its direction)."""
    seg, _ = closed_segments(xy)
    return np.arctan2(seg[:, 1], seg[:, 0])


def vertex_curvature(xy: np.ndarray) -> np.ndarray:
    """(N,) discrete curvature in 1/m at each point, left turn positive.

    The turning angle between the incoming and outgoing segment divided by the mean of their lengths
    (for points on a circle of radius R with small spacing this tends to 1/R).
    """
    seg, ln = closed_segments(xy)
    h = np.arctan2(seg[:, 1], seg[:, 0])
    turn = np.angle(np.exp(1j * (h - np.roll(h, 1))))
    return turn / (0.5 * (ln + np.roll(ln, 1)))


def vertex_normals(xy: np.ndarray) -> np.ndarray:
    """(N, 2) unit left normals at each point: the left normal of the mean of the adjacent tangents."""
    seg, ln = closed_segments(xy)
    u = seg / ln[:, None]
    t = u + np.roll(u, 1, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return np.stack([-t[:, 1], t[:, 0]], axis=-1)


def signed_area(xy: np.ndarray) -> float:
    """Shoelace area in m²: positive for a counter-clockwise loop."""
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def resample_closed(xy: np.ndarray, spacing: float, smoothing: float = 0.0) -> np.ndarray:
    """Fit a periodic cubic spline through a closed polyline and resample it at ~uniform spacing.

    Args:
        xy: (N, 2) closed polyline, N >= 4, no duplicate consecutive points.
        spacing: target point spacing in m; the count is ``round(length / spacing)``.
        smoothing: RMS deviation (m) allowed from the input points (0 = interpolate); passed to
            FITPACK as ``s = N * smoothing**2``.

    Returns:
        (M, 2) points along the spline, evenly spaced in arc length, starting at the spline point
        nearest to ``xy[0]`` (the spline's start).
    """
    xy = np.asarray(xy, dtype=np.float64)
    pts = np.vstack([xy, xy[:1]])
    _, ln = closed_segments(xy)
    u = np.concatenate([[0.0], np.cumsum(ln)])
    u /= u[-1]
    tck, _ = splprep([pts[:, 0], pts[:, 1]], u=u, per=1, s=len(xy) * smoothing**2, k=3, quiet=1)
    n_dense = max(2000, 20 * len(xy))
    ud = np.linspace(0.0, 1.0, n_dense + 1)
    dense = np.stack(splev(ud, tck), axis=-1)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(dense, axis=0).T))])
    m = max(4, round(arc[-1] / spacing))
    target = np.linspace(0.0, arc[-1], m, endpoint=False)
    ut = np.interp(target, arc, ud)
    return np.stack(splev(ut, tck), axis=-1)


def offset_closed(xy: np.ndarray, offset: float | np.ndarray) -> np.ndarray:
    """Offset each point along its vertex normal by ``offset`` m (left positive); (N, 2)."""
    return np.asarray(xy, dtype=np.float64) + np.asarray(offset, dtype=np.float64)[..., None] * vertex_normals(xy)


@numba.njit(cache=True)
def _orient(ax: float, ay: float, bx: float, by: float, cx: float, cy: float) -> float:
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


@numba.njit(cache=True)
def _on_segment(ax: float, ay: float, bx: float, by: float, cx: float, cy: float) -> bool:
    return min(ax, bx) <= cx <= max(ax, bx) and min(ay, by) <= cy <= max(ay, by)


@numba.njit(cache=True)
def _first_intersection(xy: np.ndarray) -> tuple[int, int]:
    n = xy.shape[0]
    for i in range(n):
        ax, ay = xy[i, 0], xy[i, 1]
        bx, by = xy[(i + 1) % n, 0], xy[(i + 1) % n, 1]
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue  # adjacent through the closure
            cx, cy = xy[j, 0], xy[j, 1]
            dx, dy = xy[(j + 1) % n, 0], xy[(j + 1) % n, 1]
            if max(ax, bx) < min(cx, dx) or max(cx, dx) < min(ax, bx):
                continue
            if max(ay, by) < min(cy, dy) or max(cy, dy) < min(ay, by):
                continue
            o1 = _orient(ax, ay, bx, by, cx, cy)
            o2 = _orient(ax, ay, bx, by, dx, dy)
            o3 = _orient(cx, cy, dx, dy, ax, ay)
            o4 = _orient(cx, cy, dx, dy, bx, by)
            if ((o1 > 0 and o2 < 0) or (o1 < 0 and o2 > 0)) and ((o3 > 0 and o4 < 0) or (o3 < 0 and o4 > 0)):
                return i, j
            if o1 == 0 and _on_segment(ax, ay, bx, by, cx, cy):
                return i, j
            if o2 == 0 and _on_segment(ax, ay, bx, by, dx, dy):
                return i, j
            if o3 == 0 and _on_segment(cx, cy, dx, dy, ax, ay):
                return i, j
            if o4 == 0 and _on_segment(cx, cy, dx, dy, bx, by):
                return i, j
    return -1, -1


def find_self_intersection(xy: np.ndarray) -> tuple[int, int] | None:
    """First pair (i, j) of non-adjacent segments (segment k joins point k to k+1) that touch, or None."""
    i, j = _first_intersection(np.ascontiguousarray(xy, dtype=np.float64))
    return None if i < 0 else (int(i), int(j))
