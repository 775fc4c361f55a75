"""Fast, exact Frenet projection onto a closed polyline.

``frenet(xy) -> (s, d)`` is the orthogonal projection of each point onto the nearest segment of the
polyline: ``s`` the arc length of the foot point in [0, length), ``d`` the signed distance to it
(left of the driving direction positive). It equals a brute-force search over all segments.

Speed comes from a uniform grid built once per polyline (numba): for each cell, with centre ``q``
and half-diagonal ``h``, the candidate segments are those with ``dist(q, seg) <= min_k dist(q, seg_k)
+ 2h``. For any point ``p`` in the cell the nearest segment is among them (triangle inequality), so
a query only projects onto ~10-20 segments. Points outside the grid (more than ``margin`` m off
the polyline's bounding box) fall back to a numba brute-force loop over all segments.
"""

from __future__ import annotations

import numba
import numpy as np

from megadagger.tracks.geometry import closed_segments

__all__ = ["PolylineFrenet", "progress", "unwrap_s"]


@numba.njit(cache=True)
def _seg_dist2(px: float, py: float, ax: float, ay: float, ux: float, uy: float, l2: float) -> float:
    t = ((px - ax) * ux + (py - ay) * uy) / l2
    t = min(1.0, max(0.0, t))
    dx = px - (ax + t * ux)
    dy = py - (ay + t * uy)
    return dx * dx + dy * dy


@numba.njit(cache=True)
def _build_grid(a: np.ndarray, u: np.ndarray, l2: np.ndarray, x0: float, y0: float, cell: float,
                nx: int, ny: int) -> tuple[np.ndarray, np.ndarray]:
    """CSR candidate lists per fine cell, via a coarse grid (8x8 fine cells) whose own candidate
    list (within ``best + 2H``, H its half-diagonal) is a superset of its fine cells' lists."""
    n = a.shape[0]
    fct = 8
    h = cell * np.sqrt(2.0) / 2.0
    ch = fct * h
    ncx = (nx + fct - 1) // fct
    ncy = (ny + fct - 1) // fct
    ncell = nx * ny
    dist = np.empty(n)
    cand = np.empty(n, dtype=np.int64)
    counts = np.zeros(ncell + 1, dtype=np.int64)
    idx = np.empty(0, dtype=np.int64)
    fill = np.empty(0, dtype=np.int64)
    for pass_ in range(2):
        if pass_ == 1:
            for k in range(ncell):
                counts[k + 1] += counts[k]
            idx = np.empty(counts[ncell], dtype=np.int64)
            fill = counts[:-1].copy()
        for gy in range(ncy):
            for gx in range(ncx):
                qx = x0 + (gx + 0.5) * fct * cell
                qy = y0 + (gy + 0.5) * fct * cell
                best = np.inf
                for i in range(n):
                    d = np.sqrt(_seg_dist2(qx, qy, a[i, 0], a[i, 1], u[i, 0], u[i, 1], l2[i]))
                    dist[i] = d
                    best = min(best, d)
                lim = best + 2.0 * ch + 1e-9
                nc = 0
                for i in range(n):
                    if dist[i] <= lim:
                        cand[nc] = i
                        nc += 1
                for cy in range(gy * fct, min(ny, (gy + 1) * fct)):
                    fy = y0 + (cy + 0.5) * cell
                    for cx in range(gx * fct, min(nx, (gx + 1) * fct)):
                        fx = x0 + (cx + 0.5) * cell
                        fbest = np.inf
                        for j in range(nc):
                            i = cand[j]
                            d = np.sqrt(_seg_dist2(fx, fy, a[i, 0], a[i, 1], u[i, 0], u[i, 1], l2[i]))
                            dist[i] = d
                            fbest = min(fbest, d)
                        flim = fbest + 2.0 * h + 1e-9
                        k = cy * nx + cx
                        for j in range(nc):
                            i = cand[j]
                            if dist[i] <= flim:
                                if pass_ == 0:
                                    counts[k + 1] += 1
                                else:
                                    idx[fill[k]] = i
                                    fill[k] += 1
    return counts, idx


@numba.njit(cache=True)
def _project(pts: np.ndarray, a: np.ndarray, u: np.ndarray, l2: np.ndarray, s0: np.ndarray,
             length: float, start: np.ndarray, idx: np.ndarray, x0: float, y0: float, cell: float,
             nx: int, ny: int, s_out: np.ndarray, d_out: np.ndarray, i_out: np.ndarray) -> None:
    n = a.shape[0]
    for k in range(pts.shape[0]):
        px, py = pts[k, 0], pts[k, 1]
        cx = int(np.floor((px - x0) / cell))
        cy = int(np.floor((py - y0) / cell))
        best = np.inf
        bi = 0
        if 0 <= cx < nx and 0 <= cy < ny:
            c = cy * nx + cx
            for j in range(start[c], start[c + 1]):
                i = idx[j]
                d2 = _seg_dist2(px, py, a[i, 0], a[i, 1], u[i, 0], u[i, 1], l2[i])
                if d2 < best:
                    best = d2
                    bi = i
        else:
            for i in range(n):
                d2 = _seg_dist2(px, py, a[i, 0], a[i, 1], u[i, 0], u[i, 1], l2[i])
                if d2 < best:
                    best = d2
                    bi = i
        rx, ry = px - a[bi, 0], py - a[bi, 1]
        t = min(1.0, max(0.0, (rx * u[bi, 0] + ry * u[bi, 1]) / l2[bi]))
        s = s0[bi] + t * np.sqrt(l2[bi])
        if s >= length:
            s -= length
        cross = u[bi, 0] * ry - u[bi, 1] * rx
        dist = np.sqrt(best)
        s_out[k] = s
        d_out[k] = dist if cross >= 0.0 else -dist
        i_out[k] = bi


class PolylineFrenet:
    """Frenet frame of a closed polyline (N, 2) in m; see the module docstring for the algorithm.

    Args:
        xy: (N, 2) points in driving order, not repeated at the end.
        margin: grid extends this far (m) beyond the polyline's bounding box.
        max_cells: cap on the grid size; the cell edge is at least 0.25 m and grows to respect it.
    """

    def __init__(self, xy: np.ndarray, margin: float = 6.0, max_cells: int = 40_000) -> None:
        xy = np.ascontiguousarray(xy, dtype=np.float64)
        seg, ln = closed_segments(xy)
        if np.any(ln <= 0):
            raise ValueError("polyline has duplicate consecutive points")
        self.a = xy
        self.u = np.ascontiguousarray(seg)
        self.l2 = ln**2
        self.seg_len = ln
        self.s0 = np.concatenate([[0.0], np.cumsum(ln[:-1])])
        self.length = float(ln.sum())
        lo = xy.min(axis=0) - margin
        hi = xy.max(axis=0) + margin
        span = hi - lo
        cell = max(0.25, float(np.sqrt(span[0] * span[1] / max_cells)))
        self.x0, self.y0, self.cell = float(lo[0]), float(lo[1]), cell
        self.nx = int(np.ceil(span[0] / cell))
        self.ny = int(np.ceil(span[1] / cell))
        self._grid: tuple[np.ndarray, np.ndarray] | None = None
        self._normals = np.stack([-seg[:, 1], seg[:, 0]], axis=-1) / ln[:, None]

    def _ensure_grid(self) -> tuple[np.ndarray, np.ndarray]:
        if self._grid is None:
            self._grid = _build_grid(self.a, self.u, self.l2, self.x0, self.y0, self.cell, self.nx, self.ny)
        return self._grid

    def project(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points (..., 2) → (s, d, segment index), each of shape (...)."""
        xy = np.asarray(xy, dtype=np.float64)
        if xy.shape[-1] != 2:
            raise ValueError(f"expected points with a last axis of 2, got shape {xy.shape}")
        shape = xy.shape[:-1]
        pts = np.ascontiguousarray(xy.reshape(-1, 2))
        start, idx = self._ensure_grid()
        s = np.empty(pts.shape[0])
        d = np.empty(pts.shape[0])
        i = np.empty(pts.shape[0], dtype=np.int64)
        _project(pts, self.a, self.u, self.l2, self.s0, self.length, start, idx, self.x0, self.y0,
                 self.cell, self.nx, self.ny, s, d, i)
        return s.reshape(shape), d.reshape(shape), i.reshape(shape)

    def to_xy(self, s: np.ndarray | float, d: np.ndarray | float = 0.0) -> np.ndarray:
        """Inverse map: arc length ``s`` (taken modulo length) and lateral offset ``d`` → (..., 2).

        The point is the polyline point at ``s`` moved ``d`` m along its segment's left normal.
        """
        s, d = np.broadcast_arrays(np.asarray(s, dtype=np.float64), np.asarray(d, dtype=np.float64))
        sm = np.mod(s, self.length)
        i = np.clip(np.searchsorted(self.s0, sm, side="right") - 1, 0, len(self.s0) - 1)
        t = (sm - self.s0[i]) / self.seg_len[i]
        return self.a[i] + t[..., None] * self.u[i] + d[..., None] * self._normals[i]


def unwrap_s(s: np.ndarray, length: float, axis: int = -1) -> np.ndarray:
    """Unwrap a time series of arc lengths across the start line (``np.unwrap`` with period = length).

    Jumps larger than half a lap between consecutive samples are taken as crossings of s = 0, so
    ``unwrap_s(s)[-1] - unwrap_s(s)[0]`` is the distance driven (m), negative when driving backwards.
    """
    return np.unwrap(np.asarray(s, dtype=np.float64), period=length, axis=axis)


def progress(s_start: np.ndarray | float, s_now: np.ndarray | float, length: float) -> np.ndarray:
    """Forward distance (m) along the lap from ``s_start`` to ``s_now``, in (-length/2, length/2]."""
    r = np.mod(np.asarray(s_now, dtype=np.float64) - np.asarray(s_start, dtype=np.float64), length)
    return np.where(r > 0.5 * length, r - length, r)
