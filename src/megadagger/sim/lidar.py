"""2-D LiDAR by sphere tracing on the map's Euclidean distance transform, plus other cars.

Algorithm (as f1tenth_gym): from the scan origin, step along the beam by the EDT value at the
current point until the EDT drops to ``eps`` or below or the travelled distance exceeds
``max_range``; the range is ``min(travelled, max_range)``. The EDT lookup truncates to the cell
(no interpolation). Differences from upstream, on purpose:

* beam directions are exact (upstream quantises them to a 2000-entry table);
* a ray that leaves the map has escaped into unmapped space and returns ``max_range`` (upstream
  reads the image's top-right pixel instead); a scan origin off the map gives ``max_range`` too;
* noise comes from a per-scan stream supplied by the caller, so every car and env has its own;
* other cars are ray-cast analytically as rectangles; the scan keeps the nearer hit.

Speed: rays are traced in the map's cell frame (no per-step rotation or division) and eight rays
advance in lock-step, so the CPU overlaps their dependent EDT look-ups. Kernels take explicit
beam angles, so a consumer that needs 108 beams pays for 108 rays.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from megadagger.car import (
    CAR_LENGTH,
    CAR_WIDTH,
    LIDAR_FOV,
    LIDAR_MAX_RANGE,
    LIDAR_NUM_BEAMS,
    beam_angles,
)
from megadagger.sim.rng import fill_normal, seed_streams

__all__ = ["beam_angles", "scan"]  # beam_angles is megadagger.car.beam_angles

DEFAULT_NUM_BEAMS = LIDAR_NUM_BEAMS  # megadagger.car: the car's LiDAR and footprint
DEFAULT_FOV = LIDAR_FOV  # rad
DEFAULT_MAX_RANGE = LIDAR_MAX_RANGE  # m
DEFAULT_EPS = 1e-4  # m
_GROUP = 8  # rays traced in lock-step


@nb.njit(cache=True)
def trace_rays(out: np.ndarray, x: float, y: float, cos_b: np.ndarray, sin_b: np.ndarray,
               edt: np.ndarray, ox: float, oy: float, oyaw: float, res: float,
               max_range: float, eps: float) -> None:
    """Sphere-trace the rays from world point (x, y) along world directions (cos_b, sin_b) (B,).

    Writes ranges (m) into ``out`` (B,). ``edt`` (H, W) metres; map origin (ox, oy, oyaw); cell
    size ``res``.
    """
    height, width = edt.shape
    n_beams = cos_b.shape[0]
    inv = 1.0 / res
    oc = math.cos(oyaw)
    os_ = math.sin(oyaw)
    tx = x - ox
    ty = y - oy
    # start point in cell units
    u0 = (tx * oc + ty * os_) * inv
    v0 = (-tx * os_ + ty * oc) * inv
    if u0 < 0.0 or v0 < 0.0 or u0 >= width or v0 >= height:
        out[:] = max_range
        return
    d0 = edt[int(v0), int(u0)]
    us = np.empty(_GROUP)
    vs = np.empty(_GROUP)
    du = np.empty(_GROUP)
    dv = np.empty(_GROUP)
    ds = np.empty(_GROUP)
    ts = np.empty(_GROUP)
    for b0 in range(0, n_beams, _GROUP):
        n = min(_GROUP, n_beams - b0)
        for g in range(n):
            c = cos_b[b0 + g]
            s = sin_b[b0 + g]
            du[g] = (c * oc + s * os_) * inv
            dv[g] = (-c * os_ + s * oc) * inv
            us[g] = u0
            vs[g] = v0
            ds[g] = d0
            ts[g] = d0
        active = n
        while active > 0:
            active = 0
            for g in range(n):
                d = ds[g]
                if d > eps and ts[g] <= max_range:
                    u = us[g] + d * du[g]
                    v = vs[g] + d * dv[g]
                    if u < 0.0 or v < 0.0 or u >= width or v >= height:
                        ts[g] = max_range  # escaped the map
                        ds[g] = 0.0
                    else:
                        dn = edt[int(v), int(u)]
                        ds[g] = dn
                        ts[g] += dn
                        us[g] = u
                        vs[g] = v
                        active += 1
        for g in range(n):
            out[b0 + g] = ts[g] if ts[g] < max_range else max_range


@nb.njit(cache=True)
def cast_rectangles(out: np.ndarray, x: float, y: float, cos_b: np.ndarray, sin_b: np.ndarray,
                    rects: np.ndarray, skip: int, half_l: float, half_w: float) -> None:
    """Lower ``out`` (B,) to the distance at which each ray from (x, y) enters any rectangle.

    ``rects`` (A, 3) are centre poses (x, y, yaw) of ``2·half_l × 2·half_w`` rectangles; row
    ``skip`` is ignored (the scanning car itself; pass -1 for none). A ray starting inside a
    rectangle reads 0. Rays that cannot reach a rectangle's bounding circle are culled cheaply.
    """
    radius2 = half_l * half_l + half_w * half_w
    for a in range(rects.shape[0]):
        if a == skip:
            continue
        cx = rects[a, 0]
        cy = rects[a, 1]
        cc = math.cos(rects[a, 2])
        sc = math.sin(rects[a, 2])
        rx = cx - x
        ry = cy - y
        dist2 = rx * rx + ry * ry
        # ray origin in the rectangle frame
        px = -(rx * cc + ry * sc)
        py = -(-rx * sc + ry * cc)
        for b in range(cos_b.shape[0]):
            ca = cos_b[b]
            sa = sin_b[b]
            along = rx * ca + ry * sa
            if dist2 > radius2 and (along <= 0.0 or dist2 - along * along > radius2):
                continue
            ux = ca * cc + sa * sc
            uy = -ca * sc + sa * cc
            t_near = -math.inf
            t_far = math.inf
            if abs(ux) < 1e-12:
                if px < -half_l or px > half_l:
                    continue
            else:
                t1 = (-half_l - px) / ux
                t2 = (half_l - px) / ux
                t_near = max(t_near, min(t1, t2))
                t_far = min(t_far, max(t1, t2))
            if abs(uy) < 1e-12:
                if py < -half_w or py > half_w:
                    continue
            else:
                t1 = (-half_w - py) / uy
                t2 = (half_w - py) / uy
                t_near = max(t_near, min(t1, t2))
                t_far = min(t_far, max(t1, t2))
            if t_near > t_far or t_far < 0.0:
                continue
            t = max(t_near, 0.0)
            if t < out[b]:
                out[b] = t


@nb.njit(cache=True)
def directions(yaw: float, cos_rel: np.ndarray, sin_rel: np.ndarray,
               cos_out: np.ndarray, sin_out: np.ndarray) -> None:
    """World beam directions for a car at ``yaw`` from precomputed relative cos/sin (B,)."""
    cy = math.cos(yaw)
    sy = math.sin(yaw)
    for b in range(cos_rel.shape[0]):
        cos_out[b] = cy * cos_rel[b] - sy * sin_rel[b]
        sin_out[b] = sy * cos_rel[b] + cy * sin_rel[b]


@nb.njit(cache=True)
def _scan_batch(poses: np.ndarray, cos_a: np.ndarray, sin_a: np.ndarray, relative: bool,
                edt: np.ndarray, ox: float, oy: float, oyaw: float, res: float,
                agents: np.ndarray, half_l: float, half_w: float, max_range: float,
                eps: float, noise_std: float, rng_state: np.ndarray) -> np.ndarray:
    k_n = poses.shape[0]
    n_beams = cos_a.shape[1]
    out = np.empty((k_n, n_beams))
    cw = np.empty(n_beams)
    sw = np.empty(n_beams)
    noise = np.empty(n_beams)
    shared = cos_a.shape[0] == 1
    for k in range(k_n):
        row = 0 if shared else k
        if relative:
            directions(poses[k, 2], cos_a[row], sin_a[row], cw, sw)
        else:
            cw[:] = cos_a[row]
            sw[:] = sin_a[row]
        trace_rays(out[k], poses[k, 0], poses[k, 1], cw, sw, edt, ox, oy, oyaw, res, max_range, eps)
        if agents.shape[1] > 0:
            cast_rectangles(out[k], poses[k, 0], poses[k, 1], cw, sw, agents[k], -1, half_l, half_w)
        if noise_std > 0.0:
            fill_normal(rng_state, k, noise)
            for b in range(n_beams):
                out[k, b] += noise_std * noise[b]
    return out


def scan(
    occupancy_map,
    poses: np.ndarray,
    angles: np.ndarray,
    *,
    relative: bool = True,
    agents: np.ndarray | None = None,
    max_range: float = DEFAULT_MAX_RANGE,
    eps: float = DEFAULT_EPS,
    noise_std: float = 0.0,
    rng: np.random.Generator | None = None,
    car_length: float = CAR_LENGTH,
    car_width: float = CAR_WIDTH,
) -> np.ndarray:
    """Simulated LiDAR scans.

    Args:
        occupancy_map: a :class:`megadagger.tracks.OccupancyMap` (its cached EDT is used).
        poses: (K, 3) scan origins ``x, y, yaw`` (m, m, rad).
        angles: (B,) or (K, B) beam directions in radians, relative to each pose's yaw unless
            ``relative=False`` (then world-frame directions).
        agents: optional (K, A, 3) poses of other cars, ray-cast as ``car_length × car_width``
            rectangles centred on their pose.
        max_range, eps: sphere-tracing limits (m).
        noise_std: standard deviation (m) of additive Gaussian noise, one independent stream per
            scan seeded from ``rng`` (a fresh unseeded generator if ``None``).

    Returns:
        (K, B) ranges in metres.
    """
    poses = np.ascontiguousarray(poses, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise ValueError(f"poses must have shape (K, 3), got {poses.shape}")
    if not np.isfinite(poses).all():
        raise ValueError("poses must be finite")
    k_n = poses.shape[0]
    ang = np.asarray(angles, dtype=np.float64)
    if ang.ndim == 1:
        ang = ang[None, :]  # shared by every pose
    if ang.ndim != 2 or ang.shape[0] not in (1, k_n):
        raise ValueError(f"angles must have shape (B,) or (K, B) with K={k_n}, got {np.shape(angles)}")
    if not np.isfinite(ang).all():
        raise ValueError("angles must be finite")
    if agents is None:
        ag = np.zeros((k_n, 0, 3))
    else:
        ag = np.ascontiguousarray(agents, dtype=np.float64)
        if ag.ndim != 3 or ag.shape[0] != k_n or ag.shape[2] != 3:
            raise ValueError(f"agents must have shape (K, A, 3) with K={k_n}, got {ag.shape}")
    if noise_std > 0.0:
        rng = rng if rng is not None else np.random.default_rng()
        rng_state = seed_streams(rng.integers(0, 2**63 - 1), k_n)
    else:
        rng_state = np.zeros(max(k_n, 1), dtype=np.uint64)
    ox, oy, oyaw = occupancy_map.origin
    return _scan_batch(
        poses, np.ascontiguousarray(np.cos(ang)), np.ascontiguousarray(np.sin(ang)), bool(relative),
        occupancy_map.edt, ox, oy, oyaw, occupancy_map.resolution, ag, car_length / 2.0,
        car_width / 2.0, float(max_range), float(eps), float(noise_std), rng_state,
    )
