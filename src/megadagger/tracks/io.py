"""F1TENTH track files: import (``load_f1tenth``, ``load_track``) and export (``export_track``).

A track directory holds

* a ROS map_server YAML + image (``<name>_map.yaml``; any YAML with ``resolution`` and ``origin``);
* optionally ``centerline.csv`` (or ``<name>_centerline.csv``): header ``# x_m, y_m,
  w_tr_right_m, w_tr_left_m``, comma separated, closed loop not repeated;
* optionally lane files ``lane_<k>*.csv`` (``lane_1_optim.csv`` = lane 0, the main lane, ...) and a
  raceline ``traj_race_cl.csv`` (or ``<name>_raceline.csv``) in the TUM form: ``#`` comment lines,
  then ``s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2``, first row repeated at the end.
  Only x, y and vx are read: s, heading and curvature are derived from the points.

See docs/tracks.md for what is derived when files are missing.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np
import yaml
from scipy import ndimage
from scipy.ndimage import gaussian_filter1d
from skimage.measure import find_contours

from megadagger.tracks.errors import TrackError, TrackMapError, TrackWarning
from megadagger.tracks.frenet import PolylineFrenet
from megadagger.tracks.geometry import (
    closed_segments,
    cumulative_arc_length,
    find_self_intersection,
    resample_closed,
    signed_area,
    vertex_curvature,
)
from megadagger.tracks.lane import Centerline, Lane
from megadagger.tracks.occupancy import MapError, OccupancyMap
from megadagger.tracks.speed_profile import SpeedProfileParams, longitudinal_acceleration
from megadagger.tracks.track import LaneParams, Track, make_offset_lanes

__all__ = [
    "derive_centerline",
    "export_track",
    "load_f1tenth",
    "read_centerline_csv",
    "read_tum_csv",
]

CENTERLINE_SPACING = 0.2  # m, spacing of the resampled (imported or derived) centerline
_ROUGH_TURN = 0.3  # rad: a 90th-percentile turning angle above this marks a pixel-traced centerline
ROUGH_SMOOTHING_SIGMA = 0.4  # m of arc, Gaussian low-pass of a pixel-traced centerline


# ---------------------------------------------------------------------------------------- CSV

def _read_rows(path: Path, ncols: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Numeric rows (N, ncols) of a ``#``-commented CSV (``,`` or ``;``) and their 1-based line numbers."""
    if not path.is_file():
        raise TrackError(f"{path}: {what} file not found")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise TrackError(f"{path}: cannot read {what} file ({exc})") from exc
    rows, lines = [], []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fields = [f.strip() for f in re.split(r"[;,]", line)]
        if len(fields) != ncols:
            raise TrackError(f"{path}: line {lineno}: expected {ncols} columns, got {len(fields)}")
        try:
            vals = [float(f) for f in fields]
        except ValueError as exc:
            raise TrackError(f"{path}: line {lineno}: not a number ({exc})") from exc
        if not all(np.isfinite(vals)):
            raise TrackError(f"{path}: line {lineno}: non-finite value (NaN or inf)")
        rows.append(vals)
        lines.append(lineno)
    if not rows:
        raise TrackError(f"{path}: no data rows in {what} file")
    return np.asarray(rows, dtype=np.float64), np.asarray(lines, dtype=np.int64)


def _validate_closed(xy: np.ndarray, lines: np.ndarray, path: Path, what: str) -> None:
    n = len(xy)
    if n < 4:
        raise TrackError(f"{path}: {what} has {n} distinct points, fewer than 4")
    _, ln = closed_segments(xy)
    dup = np.nonzero(ln <= 1e-9)[0]
    if len(dup):
        i = int(dup[0])
        raise TrackError(f"{path}: line {lines[(i + 1) % n]}: duplicate consecutive point "
                         f"(same as line {lines[i]})")
    gap, interior = float(ln[-1]), float(ln[:-1].max())
    if gap > max(1.0, 2.0 * interior):
        raise TrackError(f"{path}: {what} is not closed: its last point (line {lines[-1]}) is {gap:.2f} m "
                         f"from its first (line {lines[0]}), the longest other step is {interior:.2f} m")
    hit = find_self_intersection(xy)
    if hit is not None:
        i, j = hit
        raise TrackError(f"{path}: {what} is self-intersecting: the segment from line {lines[i]} to "
                         f"{lines[(i + 1) % n]} crosses the one from line {lines[j]} to {lines[(j + 1) % n]}")


def _drop_repeated_last(vals: np.ndarray, lines: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if len(vals) >= 2 and np.allclose(vals[0], vals[-1], atol=1e-6, rtol=0.0):
        return vals[:-1], lines[:-1]
    if len(vals) >= 2 and np.allclose(vals[0, 1:3], vals[-1, 1:3], atol=1e-6, rtol=0.0):
        return vals[:-1], lines[:-1]
    return vals, lines


def read_centerline_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Read and validate a centerline CSV → ``(xy (N,2), w_right (N,), w_left (N,), line numbers)``.

    A last row repeating the first is dropped. Raises :class:`TrackError` naming the file and line.
    """
    path = Path(path)
    vals, lines = _read_rows(path, 4, "centerline")
    if len(vals) >= 2 and np.allclose(vals[0, :2], vals[-1, :2], atol=1e-6, rtol=0.0):
        vals, lines = vals[:-1], lines[:-1]
    bad = np.nonzero((vals[:, 2] <= 0) | (vals[:, 3] <= 0))[0]
    if len(bad):
        raise TrackError(f"{path}: line {lines[bad[0]]}: track widths must be positive")
    _validate_closed(vals[:, :2], lines, path, "centerline")
    return vals[:, :2].copy(), vals[:, 2].copy(), vals[:, 3].copy(), lines


def read_tum_csv(path: str | Path, what: str = "lane") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read and validate a TUM ``s; x; y; psi; kappa; vx; ax`` file → ``(xy (N,2), vx (N,), lines)``.

    The repeated last row is dropped; psi, kappa, s and ax are ignored (derived from the points).
    """
    path = Path(path)
    vals, lines = _read_rows(path, 7, what)
    vals, lines = _drop_repeated_last(vals, lines)
    bad = np.nonzero(vals[:, 5] < 0)[0]
    if len(bad):
        raise TrackError(f"{path}: line {lines[bad[0]]}: negative speed vx")
    xy = vals[:, 1:3].copy()
    _validate_closed(xy, lines, path, what)
    return xy, vals[:, 5].copy(), lines


def _check_free(occ: OccupancyMap, xy: np.ndarray, lines: np.ndarray | None, path: Path | str, what: str) -> None:
    """Raise when any segment of the closed polyline passes through an occupied cell."""
    seg, ln = closed_segments(xy)
    k = np.maximum(1, np.ceil(ln / (0.5 * occ.resolution)).astype(np.int64))
    base = np.repeat(np.arange(len(xy)), k)
    t = np.concatenate([np.arange(n) / n for n in k])
    pts = xy[base] + t[:, None] * seg[base]
    hit = np.nonzero(occ.is_occupied(pts))[0]
    if len(hit):
        i = int(base[hit[0]])
        j = (i + 1) % len(xy)
        p = pts[hit[0]]
        where = f"from line {lines[i]} to {lines[j]}" if lines is not None else f"from point {i} to {j}"
        raise TrackError(f"{path}: the {what} runs through a wall (or off the map) {where}, "
                         f"at ({p[0]:.2f}, {p[1]:.2f})")


# ------------------------------------------------------------------------------ centerline work

def _is_rough(xy: np.ndarray) -> bool:
    seg, _ = closed_segments(xy)
    h = np.arctan2(seg[:, 1], seg[:, 0])
    turn = np.abs(np.angle(np.exp(1j * (h - np.roll(h, 1)))))
    return bool(np.percentile(turn, 90) > _ROUGH_TURN)


def _smooth_centerline(xy: np.ndarray) -> np.ndarray:
    """Resample a centerline every 0.2 m; a pixel-traced (rough) one is first linearly resampled
    every 5 cm and low-passed with a circular Gaussian of ``ROUGH_SMOOTHING_SIGMA`` m of arc."""
    if _is_rough(xy):
        s, length = cumulative_arc_length(xy)
        t = np.linspace(0.0, length, int(length / 0.05), endpoint=False)
        closed = np.vstack([xy, xy[:1]])
        sc = np.concatenate([s, [length]])
        fine = np.stack([np.interp(t, sc, closed[:, 0]), np.interp(t, sc, closed[:, 1])], axis=-1)
        xy = gaussian_filter1d(fine, ROUGH_SMOOTHING_SIGMA / (length / len(t)), axis=0, mode="wrap")
    return resample_closed(xy, CENTERLINE_SPACING)


def derive_centerline(occ: OccupancyMap, where: str = "map") -> np.ndarray:
    """Centerline (M, 2), counter-clockwise, derived from a map with a closed corridor.

    The corridor is the 4-connected free component that does not touch the image border and has
    exactly one hole (a ring). Its medial line is the zero level set of ``d_inner - d_outer`` (EDT to
    the hole side minus EDT to the outside), traced with marching squares and smoothed. Raises
    :class:`TrackError` asking for a centerline.csv when no such ring exists.
    """
    free = ~occ.occupied
    labels, n = ndimage.label(free)
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    best, best_size = None, 0
    sizes = ndimage.sum_labels(np.ones_like(labels), labels, index=np.arange(1, n + 1))
    for lab in np.argsort(-sizes) + 1:
        if lab in border or sizes[lab - 1] < 100:
            continue
        comp = labels == lab
        filled = ndimage.binary_fill_holes(comp)
        _, n_holes = ndimage.label(filled & ~comp)
        if n_holes == 1 and sizes[lab - 1] > best_size:
            best, best_size = comp, sizes[lab - 1]
            break
    if best is None:
        raise TrackError(f"{where}: cannot derive a centerline: no closed ring-shaped free corridor "
                         "bounded by walls on both sides; provide a centerline.csv")
    filled = ndimage.binary_fill_holes(best)
    inner = filled & ~best
    outer = ~filled
    f = ndimage.distance_transform_edt(~inner) - ndimage.distance_transform_edt(~outer)
    contours = [c for c in find_contours(f, 0.0) if np.allclose(c[0], c[-1]) and len(c) > 20]
    if not contours:
        raise TrackError(f"{where}: cannot derive a centerline (no closed medial line); provide a centerline.csv")
    c = max(contours, key=len)[:-1]
    xy = occ.map_to_world((c[:, ::-1] + 0.5) * occ.resolution)
    if signed_area(xy) < 0:
        xy = xy[::-1]
    return resample_closed(xy, CENTERLINE_SPACING, 0.5 * occ.resolution)


def _orient_like(xy: np.ndarray, ref: Lane) -> bool:
    """Whether polyline ``xy`` runs the same way as lane ``ref`` (majority of tangent dot products)."""
    proj = PolylineFrenet(xy)
    _, _, seg = proj.project(ref.xy)
    u = proj.u[seg] / proj.seg_len[seg, None]
    v = np.stack([np.cos(ref.heading), np.sin(ref.heading)], axis=-1)
    return float(np.mean(np.sum(u * v, axis=1))) >= 0.0


def _reverse(xy: np.ndarray) -> np.ndarray:
    return np.concatenate([xy[:1], xy[:0:-1]])


# ---------------------------------------------------------------------------------- discovery

def _yaml_problem(exc: Exception) -> str:
    mark = getattr(exc, "problem_mark", None)
    what = getattr(exc, "problem", None) or type(exc).__name__
    return f"line {mark.line + 1}: {what}" if mark is not None else str(what)


def _check_listable(directory: Path) -> None:
    """``TrackError`` if ``directory`` cannot be listed (``Path.glob`` would find nothing there)."""
    try:
        with os.scandir(directory) as entries:
            next(entries, None)
    except OSError as exc:
        raise TrackError(f"cannot list the track directory {directory}: "
                         f"{exc.strerror or type(exc).__name__}") from exc
    if not os.access(directory, os.R_OK | os.X_OK):
        raise TrackError(f"cannot list the track directory {directory}: Permission denied")


def _find_map_yaml(directory: Path) -> Path:
    _check_listable(directory)
    cands, rejected = [], []
    for p in sorted([*directory.glob("*.yaml"), *directory.glob("*.yml")]):
        try:
            meta = yaml.safe_load(p.read_text())
        except yaml.YAMLError as exc:
            rejected.append(f"{p.name} does not parse as YAML ({_yaml_problem(exc)})")
            continue
        except (UnicodeDecodeError, OSError) as exc:
            rejected.append(f"{p.name} is not readable text ({type(exc).__name__})")
            continue
        if isinstance(meta, dict) and "resolution" in meta and "origin" in meta:
            cands.append(p)
        else:
            missing = [k for k in ("resolution", "origin") if not isinstance(meta, dict) or k not in meta]
            rejected.append(f"{p.name} has no {' or '.join(repr(k) for k in missing)}")
    if not cands:
        found = f"; found: {'; '.join(rejected)}" if rejected else ""
        raise TrackError(f"{directory}: no map YAML (a .yaml with 'resolution' and 'origin') in the "
                         f"directory{found}")
    if len(cands) > 1:
        pref = [p for p in cands if p.stem.endswith("_map")] or [p for p in cands if p.stem == directory.name]
        if len(pref) != 1:
            raise TrackError(f"{directory}: several map YAMLs ({', '.join(p.name for p in cands)}); "
                             "pass the one to use")
        cands = pref
    return cands[0]


def _find_one(directory: Path, names: list[str], pattern: str) -> Path | None:
    for n in names:
        if (directory / n).is_file():
            return directory / n
    found = sorted(directory.glob(pattern))
    if len(found) > 1:
        raise TrackError(f"{directory}: several files match {pattern}: {', '.join(p.name for p in found)}")
    return found[0] if found else None


def _lane_files(directory: Path) -> list[Path]:
    rx = re.compile(r"lane_(\d+).*\.csv$")
    found = [(int(m.group(1)), p) for p in directory.iterdir() if (m := rx.match(p.name))]
    found.sort()
    nums = [k for k, _ in found]
    if len(set(nums)) != len(nums):
        raise TrackError(f"{directory}: two lane files share a number: {', '.join(p.name for _, p in found)}")
    return [p for _, p in found]


# ------------------------------------------------------------------------------------- import

def load_f1tenth(path: str | Path, name: str | None = None, lane_params: LaneParams | None = None,
                 speed_params: SpeedProfileParams | None = None) -> Track:
    """Load a track in F1TENTH form from a directory or a map YAML path.

    With a YAML path the CSVs are looked up beside it. Lanes come from the lane files when present
    (their points and ``vx`` kept as they are, lane 0 = the lowest-numbered file, driving direction
    = its point order); otherwise they are offsets of the centerline (:class:`LaneParams`). The
    centerline comes from ``centerline.csv`` (oriented like lane 0, smoothed if pixel-traced, and
    resampled every 0.2 m, starting next to lane 0's first point) or, without one, is derived from
    the map (:func:`derive_centerline`). Raises :class:`TrackError` on any problem.
    """
    path = Path(path)
    if path.is_dir():
        directory, yaml_path = path, _find_map_yaml(path)
    elif path.is_file() and path.suffix in (".yaml", ".yml"):
        directory, yaml_path = path.parent, path
        _check_listable(directory)
    elif path.exists():
        raise TrackError(f"{path}: expected a track directory or a map .yaml file")
    else:
        raise TrackError(f"{path}: no such track directory or file")
    if name is None:
        name = directory.name if path.is_dir() else re.sub(r"_map$", "", yaml_path.stem)
    try:
        occ = OccupancyMap.from_yaml(yaml_path)
    except MapError as exc:
        raise TrackMapError(str(exc)) from exc

    lanes: list[Lane] = []
    ignored: list[str] = []
    for lp in _lane_files(directory):
        xy, vx, lines = read_tum_csv(lp, "lane")
        try:
            _check_free(occ, xy, lines, lp, "lane")
        except TrackError as exc:
            # a lane that crosses a wall cannot be driven: lanes come from the centerline instead
            warnings.warn(f"{exc}; ignoring the lane files, lanes are offsets of the centerline",
                          TrackWarning, stacklevel=2)
            ignored.append("lane files")
            lanes = []
            break
        lane = Lane.from_points(xy, speed=vx)
        if lanes and not _orient_like(lane.xy, lanes[0]):
            raise TrackError(f"{lp}: this lane runs the opposite way to lane 0 ({_lane_files(directory)[0].name})")
        lanes.append(lane)

    cl_path = _find_one(directory, ["centerline.csv"], "*_centerline.csv")
    if cl_path is not None:
        raw, w_r, w_l, lines = read_centerline_csv(cl_path)
        _check_free(occ, raw, lines, cl_path, "centerline")
        if lanes and not _orient_like(raw, lanes[0]):
            raw, w_r, w_l = _reverse(raw), _reverse(w_l[:, None])[:, 0], _reverse(w_r[:, None])[:, 0]
        xy = _smooth_centerline(raw)
        # widths at the new points: linear between the two rows of the nearest raw segment
        proj = PolylineFrenet(raw)
        s_new, _, seg = proj.project(xy)
        t = (s_new - proj.s0[seg]) / proj.seg_len[seg]
        t = np.where(t < 0, t + proj.length / proj.seg_len[seg], t).clip(0, 1)
        nxt = (seg + 1) % len(raw)
        w_right = (1 - t) * w_r[seg] + t * w_r[nxt]
        w_left = (1 - t) * w_l[seg] + t * w_l[nxt]
        where = str(cl_path)
    else:
        xy = derive_centerline(occ, where=str(yaml_path))
        if lanes and not _orient_like(xy, lanes[0]):
            xy = _reverse(xy)
        w_right = w_left = occ.distance(xy)
        where = f"{yaml_path} (derived centerline)"
    ref = lanes[0].xy[0] if lanes else xy[0]
    i0 = int(np.argmin(np.linalg.norm(xy - ref, axis=1)))
    xy, w_right, w_left = (np.roll(a, -i0, axis=0) for a in (xy, w_right, w_left))
    _check_free(occ, xy, None, where, "smoothed centerline")
    centerline = Centerline.from_points_and_widths(xy, w_right, w_left, speed_params)
    if not lanes:
        lanes = make_offset_lanes(centerline, occ, lane_params, speed_params, where=str(directory))

    raceline = None
    rl_path = _find_one(directory, ["traj_race_cl.csv"], "*_raceline.csv")
    if rl_path is not None:
        # the raceline is optional (no lane is made from it): a bad one is left out with a warning
        try:
            rxy, rvx, rlines = read_tum_csv(rl_path, "raceline")
            _check_free(occ, rxy, rlines, rl_path, "raceline")
            raceline = Lane.from_points(rxy, speed=rvx)
        except TrackError as exc:
            warnings.warn(f"{exc}; the raceline is ignored (the lanes do not use it)",
                          TrackWarning, stacklevel=2)
            ignored.append("raceline")
    return Track(name=name, map=occ, centerline=centerline, lanes=lanes, raceline=raceline,
                 source=path, meta={"centerline_source": "file" if cl_path else "derived",
                                    "ignored": ignored})


# ------------------------------------------------------------------------------------- export

def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name) or "track"


def _write_tum(path: Path, lane: Lane, title: str) -> None:
    psi = np.angle(np.exp(1j * (lane.heading - 0.5 * np.pi)))  # TUM convention: 0 = north
    ax = longitudinal_acceleration(lane.speed, lane.seg_len)
    kappa = vertex_curvature(lane.xy)
    rows = np.column_stack([lane.s, lane.xy, psi, kappa, lane.speed, ax])
    rows = np.vstack([rows, rows[:1]])
    rows[-1, 0] = lane.length
    lines = [f"# {title}", "# written by megadagger", "# s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2"]
    lines += ["; ".join(f"{v:.7f}" for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")


def export_track(track: Track, directory: str | Path) -> Path:
    """Write ``track`` in F1TENTH form into ``directory`` (created) and return the directory.

    Files: ``<name>_map.yaml`` + ``<name>_map.png``, ``centerline.csv`` (``x_m, y_m, w_tr_right_m,
    w_tr_left_m``), ``lane_<k+1>_optim.csv`` for lane k and, if the track has one,
    ``traj_race_cl.csv``; the CSVs in TUM form (psi = heading - pi/2, first row repeated at the
    end). ``load_track(directory)`` reads it back.

    The files are written into a temporary folder first and moved in only when all are written, so
    a failure (a full disk, a bad value) leaves ``directory`` as it was; the error propagates.
    """
    directory = Path(directory)
    new = not directory.exists()
    directory.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{directory.name}.export-",
                                  dir=directory.parent if new else directory))
    try:
        _write_f1tenth(track, stage)
        if new:
            os.chmod(stage, 0o755)  # mkdtemp makes it private
            os.rename(stage, directory)
            return directory
        for old in directory.glob("lane_*.csv"):  # lanes of a previous track with more of them
            if not (stage / old.name).exists():
                old.unlink()
        for f in sorted(stage.iterdir()):
            os.replace(f, directory / f.name)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return directory


def _write_f1tenth(track: Track, directory: Path) -> None:
    stem = _safe_name(track.name)
    track.map.to_yaml(directory / f"{stem}_map.yaml")
    cl = track.centerline
    rows = np.column_stack([cl.xy, cl.w_right, cl.w_left])
    text = "# x_m, y_m, w_tr_right_m, w_tr_left_m\n" + "".join(
        ", ".join(f"{v:.7f}" for v in r) + "\n" for r in rows)
    (directory / "centerline.csv").write_text(text)
    for k, lane in enumerate(track.lanes):
        _write_tum(directory / f"lane_{k + 1}_optim.csv", lane, f"{track.name} lane {k}")
    if track.raceline is not None:
        _write_tum(directory / "traj_race_cl.csv", track.raceline, f"{track.name} raceline")
