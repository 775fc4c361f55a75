"""Procedural, seeded, deterministic track generator.

Pipeline (one *attempt*; attempt ``a`` of seed ``seed`` draws from
``np.random.default_rng(np.random.SeedSequence([seed, a]))``):

1. ``n`` control points (``n_control`` range) at sorted random angles and random radii in
   ``radius_range`` (x the unit circle): an angularly sorted, star-shaped polygon;
2. a periodic interpolating cubic spline through them (``scipy.interpolate.splprep(per=1)``),
   scaled so that its length is ``length`` m, resampled every ``point_spacing`` m and oriented
   counter-clockwise (``direction="ccw"``) or clockwise (``"cw"``);
3. rejection rules, in this order (a rejected attempt moves on to attempt ``a + 1``):

   * **radius**: the discrete curvature exceeds ``1 / min_radius`` somewhere;
   * **self-intersection**: two non-adjacent centerline segments touch;
   * **self-contact**: two centerline points closer in space than ``width + contact_gap`` while
     more than ``pi/2 · (width + contact_gap)`` apart along the loop (the shorter way). On a curve
     whose radius is never below ``min_radius`` (>= (width + contact_gap)/2) two points that close
     in space are at most that far apart along the loop, so only genuinely different parts of the
     track are caught;

4. rasterisation at ``resolution`` m/px (default 0.0625, like the paper's maps): with ``r`` the
   exact distance from a pixel centre to the centerline polyline, the pixel is **free** when
   ``r <= width/2`` (the corridor), **wall** when ``width/2 < r <= width/2 + wall_thickness``, and
   free again outside: thin walls with free space on both sides, the convention of the paper's maps.
   The map origin is the lower-left corner of the centerline's bounding box grown by
   ``width/2 + wall_thickness + map_margin`` (snapped to the pixel grid), yaw 0;
5. lanes as offsets of the centerline (:func:`megadagger.tracks.track.make_offset_lanes`).

After ``max_attempts`` rejected attempts :class:`TrackError` is raised. With explicit
``control_points`` (used by the built-in tracks) steps 1 and the retries are skipped.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import distance_transform_edt
from scipy.spatial import cKDTree

from megadagger.tracks.errors import TrackError
from megadagger.tracks.geometry import (
    closed_segments,
    cumulative_arc_length,
    find_self_intersection,
    resample_closed,
    signed_area,
    vertex_curvature,
)
from megadagger.tracks.lane import Centerline
from megadagger.tracks.occupancy import OccupancyMap
from megadagger.tracks.speed_profile import SpeedProfileParams
from megadagger.tracks.track import LaneParams, Track, make_offset_lanes

__all__ = [
    "GeneratorParams",
    "find_self_contact",
    "generate_centerline",
    "generate_track",
    "rasterise_corridor",
]

MIN_LENGTH_M = 150.0
MAX_LENGTH_M = 500.0


@dataclass(frozen=True)
class GeneratorParams:
    """Parameters of the generator (lengths in m).

    Attributes:
        length: centerline lap length, in [150, 500].
        width: corridor width wall to wall (the paper's maps: ~2.9-3.0).
        min_radius: minimum centerline radius of curvature.
        direction: ``"ccw"`` or ``"cw"`` driving direction.
        n_control: inclusive range of the number of random control points.
        radius_range: radii of the control points relative to the unit circle.
        contact_gap: required extra space between the corridors of two different track parts.
        point_spacing: centerline point spacing.
        resolution: map resolution, m/px.
        wall_thickness: thickness of the wall ring (default 3 px).
        map_margin: free border around the outer wall.
        max_attempts: attempts before giving up.
    """

    length: float = 160.0
    width: float = 3.0
    min_radius: float = 2.0
    direction: str = "ccw"
    n_control: tuple[int, int] = (8, 14)
    radius_range: tuple[float, float] = (0.45, 1.0)
    contact_gap: float = 0.6
    point_spacing: float = 0.2
    resolution: float = 0.0625
    wall_thickness: float = 0.1875
    map_margin: float = 3.0
    max_attempts: int = 200
    lanes: LaneParams = field(default_factory=LaneParams)
    speed: SpeedProfileParams = field(default_factory=SpeedProfileParams)

    def validate(self) -> None:
        """Raise :class:`TrackError` for out-of-range parameters."""
        if not MIN_LENGTH_M <= self.length <= MAX_LENGTH_M:
            raise TrackError(f"generator: length must be in [{MIN_LENGTH_M:g}, {MAX_LENGTH_M:g}] m, got {self.length}")
        if not 1.0 <= self.width <= 10.0:
            raise TrackError(f"generator: width must be in [1, 10] m, got {self.width}")
        if not self.min_radius > 0:
            raise TrackError(f"generator: min_radius must be positive, got {self.min_radius}")
        if self.direction not in ("ccw", "cw"):
            raise TrackError(f"generator: direction must be 'ccw' or 'cw', got {self.direction!r}")
        lo, hi = self.n_control
        if not 4 <= lo <= hi:
            raise TrackError(f"generator: n_control must satisfy 4 <= min <= max, got {self.n_control}")
        if self.resolution <= 0 or self.wall_thickness < self.resolution:
            raise TrackError("generator: need resolution > 0 and wall_thickness >= resolution")


def find_self_contact(xy: np.ndarray, width: float, gap: float) -> tuple[int, int, float] | None:
    """The closest pair (i, j, distance m) violating the self-contact rule (see module doc), or None."""
    d_min = width + gap
    s, length = cumulative_arc_length(xy)
    pairs = cKDTree(xy).query_pairs(d_min, output_type="ndarray")
    if len(pairs) == 0:
        return None
    ds = np.abs(s[pairs[:, 0]] - s[pairs[:, 1]])
    ds = np.minimum(ds, length - ds)
    bad = pairs[ds > 0.5 * np.pi * d_min]
    if len(bad) == 0:
        return None
    dist = np.linalg.norm(xy[bad[:, 0]] - xy[bad[:, 1]], axis=1)
    k = int(np.argmin(dist))
    return int(bad[k, 0]), int(bad[k, 1]), float(dist[k])


def _rejection(xy: np.ndarray, p: GeneratorParams) -> str | None:
    kappa = np.abs(vertex_curvature(xy))
    if kappa.max() > 1.0 / p.min_radius:
        return f"radius {1.0 / kappa.max():.2f} m < min_radius {p.min_radius} m"
    hit = find_self_intersection(xy)
    if hit is not None:
        return f"self-intersection between segments {hit[0]} and {hit[1]}"
    contact = find_self_contact(xy, p.width, p.contact_gap)
    if contact is not None:
        i, j, dist = contact
        return f"self-contact: points {i} and {j} are {dist:.2f} m apart (< {p.width + p.contact_gap:.2f} m)"
    return None


def _shape_to_centerline(ctrl: np.ndarray, p: GeneratorParams) -> np.ndarray:
    ctrl = np.asarray(ctrl, dtype=np.float64)
    if signed_area(ctrl) < 0:
        ctrl = np.concatenate([ctrl[:1], ctrl[:0:-1]])
    unit = resample_closed(ctrl, spacing=1e-3 * cumulative_arc_length(ctrl)[1])
    unit -= unit.mean(axis=0)
    scaled = unit * (p.length / cumulative_arc_length(unit)[1])
    xy = resample_closed(scaled, p.point_spacing)
    xy = xy * (p.length / cumulative_arc_length(xy)[1])  # exact polyline length
    if p.direction == "cw":
        xy = np.concatenate([xy[:1], xy[:0:-1]])
    return xy


def generate_centerline(seed: int, params: GeneratorParams | None = None,
                        control_points: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """A centerline (M, 2) m passing the rejection rules, and the attempt number that produced it.

    Raises :class:`TrackError` after ``max_attempts`` rejections (or at once, naming the rule, for
    explicit ``control_points``).
    """
    p = params or GeneratorParams()
    p.validate()
    if control_points is not None:
        xy = _shape_to_centerline(control_points, p)
        why = _rejection(xy, p)
        if why:
            raise TrackError(f"generator: the given control points are rejected: {why}")
        return xy, 0
    last = ""
    for attempt in range(p.max_attempts):
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), attempt]))
        n = int(rng.integers(p.n_control[0], p.n_control[1] + 1))
        ang = np.sort(rng.uniform(0.0, 2.0 * np.pi, n))
        rad = rng.uniform(p.radius_range[0], p.radius_range[1], n)
        ctrl = np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=-1)
        if np.any(np.linalg.norm(np.diff(np.vstack([ctrl, ctrl[:1]]), axis=0), axis=1) < 1e-3):
            continue
        xy = _shape_to_centerline(ctrl, p)
        last = _rejection(xy, p) or ""
        if not last:
            return xy, attempt
    raise TrackError(f"generator: seed {seed}: no acceptable track in {p.max_attempts} attempts (last: {last})")


def rasterise_corridor(xy: np.ndarray, p: GeneratorParams) -> OccupancyMap:
    """Occupancy map of the corridor around centerline ``xy`` (see module doc, step 4)."""
    res = p.resolution
    half = 0.5 * p.width
    outer = half + p.wall_thickness
    pad = outer + p.map_margin
    lo = np.floor((xy.min(axis=0) - pad) / res) * res
    hi = xy.max(axis=0) + pad
    w, h = (int(v) for v in np.ceil((hi - lo) / res))
    # dense polyline points (<= 1 cm apart) for exact-enough point-to-polyline distances
    seg, ln = closed_segments(xy)
    k = np.maximum(1, np.ceil(ln / 0.01).astype(np.int64))
    t = np.concatenate([np.arange(n) / n for n in k])
    base = np.repeat(np.arange(len(xy)), k)
    dense = xy[base] + t[:, None] * seg[base]
    # candidate band: pixels whose (coarse) distance to a centerline pixel is below outer + 2 px
    cells = np.floor((dense - lo) / res).astype(np.int64)
    mark = np.ones((h, w), dtype=bool)
    mark[cells[:, 1], cells[:, 0]] = False
    band = distance_transform_edt(mark) * res <= outer + 2 * res
    rows, cols = np.nonzero(band)
    centres = lo + (np.stack([cols, rows], axis=-1) + 0.5) * res
    dist, _ = cKDTree(dense).query(centres)
    occupied = np.zeros((h, w), dtype=bool)
    wall = (dist > half) & (dist <= outer)
    occupied[rows[wall], cols[wall]] = True
    return OccupancyMap(occupied=occupied, resolution=res, origin=(float(lo[0]), float(lo[1]), 0.0))


def track_from_centerline(name: str, xy: np.ndarray, p: GeneratorParams, meta: dict[str, object]) -> Track:
    """Rasterise ``xy`` and build the centerline (wall distances = width/2) and offset lanes."""
    occ = rasterise_corridor(xy, p)
    half = np.full(len(xy), 0.5 * p.width)
    cl = Centerline.from_points_and_widths(xy, half, half, p.speed)
    lanes = make_offset_lanes(cl, occ, p.lanes, p.speed, where=f"generated track {name!r}")
    return Track(name=name, map=occ, centerline=cl, lanes=lanes, meta=meta)


def generate_track(seed: int = 0, length: float = 160.0, width: float = 3.0, min_radius: float = 2.0,
                   direction: str = "ccw", name: str | None = None, *,
                   params: GeneratorParams | None = None,
                   control_points: np.ndarray | None = None) -> Track:
    """Generate a track (deterministic in its arguments).

    Args:
        seed: random seed (ignored with ``control_points``).
        length: lap length, m (150-500).
        width: corridor width wall to wall, m.
        min_radius: minimum centerline radius, m.
        direction: ``"ccw"`` or ``"cw"``.
        name: track name; default ``gen-s<seed>-<length>m``.
        params: full parameters; when given, ``length``/``width``/``min_radius``/``direction`` are
            ignored.
        control_points: (n, 2) shape to use instead of random points (any scale; it is rescaled).

    Returns:
        The :class:`Track`; ``track.meta`` records the seed, attempt and parameters.
    """
    if params is None:
        params = GeneratorParams(length=float(length), width=float(width), min_radius=float(min_radius),
                                 direction=direction)
    xy, attempt = generate_centerline(seed, params, control_points)
    name = name or f"gen-s{seed}-{params.length:g}m"
    meta: dict[str, object] = {"seed": int(seed), "attempt": attempt, "length": params.length,
                               "width": params.width, "min_radius": params.min_radius,
                               "direction": params.direction}
    return track_from_centerline(name, xy, params, meta)
