"""Occupancy grid maps in the ROS ``map_server`` format, and their distance transform.

A map is a YAML file (``image``, ``resolution``, ``origin [x, y, yaw]``, ``negate``,
``occupied_thresh``, ``free_thresh``) beside a PNG/PGM image. Conventions, as in ROS and
f1tenth_gym:

* the image's top row is the map's far edge: after loading, ``occupied[0]`` is the row that touches
  the origin (row index grows with map y, column index with map x);
* ``origin`` is the world pose of the lower-left corner of cell ``(0, 0)``;
* cell ``(r, c)`` spans ``[c·res, (c+1)·res) × [r·res, (r+1)·res)`` in the map frame.

Thresholding defaults to f1tenth_gym's rule (a grey level <= 128 is occupied, ``negate`` and the
thresholds ignored) so scans match upstream; ``honour_thresholds=True`` applies the map_server rule
instead (``p = (255 - v)/255``, or ``v/255`` when ``negate``; occupied when ``p > occupied_thresh``).

The Euclidean distance transform (EDT, metres from each free cell centre to the nearest occupied
cell centre, 0 on occupied cells) is computed once, lazily, and shared by every consumer.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from PIL import Image, UnidentifiedImageError
from scipy.ndimage import distance_transform_edt

__all__ = ["MapError", "OccupancyMap"]

_IMAGE_SUFFIXES = (".png", ".pgm")


class MapError(ValueError):
    """A map YAML or image is missing, unreadable or malformed. The message names the file/field."""


@dataclass(eq=False)
class OccupancyMap:
    """An occupancy grid with its world placement.

    Attributes:
        occupied: (H, W) bool, ``True`` where a cell is an obstacle; row 0 touches the origin.
        resolution: cell size in metres.
        origin: (x, y, yaw) world pose of the lower-left corner of cell (0, 0), metres / radians.
        source: the file the map came from, if any (for error messages).
    """

    occupied: np.ndarray
    resolution: float
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    source: Path | None = None
    _edt: np.ndarray | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        occ = np.asarray(self.occupied)
        if occ.ndim != 2 or occ.shape[0] < 2 or occ.shape[1] < 2:
            raise MapError(f"{self._where()}: occupancy grid must be 2-D with at least 2x2 cells, got shape {occ.shape}")
        self.occupied = np.ascontiguousarray(occ, dtype=bool)
        if not (np.isfinite(self.resolution) and self.resolution > 0):
            raise MapError(f"{self._where()}: field 'resolution' must be a positive number, got {self.resolution!r}")
        self.resolution = float(self.resolution)
        if len(self.origin) != 3 or not all(np.isfinite(v) for v in self.origin):
            raise MapError(f"{self._where()}: field 'origin' must be three finite numbers [x, y, yaw], got {self.origin!r}")
        self.origin = tuple(float(v) for v in self.origin)  # type: ignore[assignment]

    def _where(self) -> str:
        return str(self.source) if self.source is not None else "map"

    # ------------------------------------------------------------------ geometry
    @property
    def height(self) -> int:
        """Number of rows (cells along map y)."""
        return int(self.occupied.shape[0])

    @property
    def width(self) -> int:
        """Number of columns (cells along map x)."""
        return int(self.occupied.shape[1])

    @property
    def edt(self) -> np.ndarray:
        """(H, W) float64 distance in metres from each cell to the nearest occupied cell (0 on walls).

        Computed on first access and cached: every car and env sharing this map shares it.
        """
        if self._edt is None:
            if self.occupied.all():
                raise MapError(f"{self._where()}: the map has no free cell")
            edt = self.resolution * distance_transform_edt(~self.occupied)
            self._edt = np.ascontiguousarray(edt, dtype=np.float64)
        return self._edt

    def world_to_map(self, xy: np.ndarray) -> np.ndarray:
        """World coordinates (..., 2) → map-frame coordinates (..., 2) in metres."""
        xy = np.asarray(xy, dtype=np.float64)
        ox, oy, oyaw = self.origin
        c, s = np.cos(oyaw), np.sin(oyaw)
        tx, ty = xy[..., 0] - ox, xy[..., 1] - oy
        return np.stack([tx * c + ty * s, -tx * s + ty * c], axis=-1)

    def map_to_world(self, xy_map: np.ndarray) -> np.ndarray:
        """Map-frame coordinates (..., 2) → world coordinates (..., 2)."""
        xy_map = np.asarray(xy_map, dtype=np.float64)
        ox, oy, oyaw = self.origin
        c, s = np.cos(oyaw), np.sin(oyaw)
        return np.stack(
            [ox + xy_map[..., 0] * c - xy_map[..., 1] * s, oy + xy_map[..., 0] * s + xy_map[..., 1] * c],
            axis=-1,
        )

    def world_to_cell(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World coordinates (..., 2) → (rows, cols, inside) with truncating cell lookup."""
        m = self.world_to_map(xy)
        cols = np.floor(m[..., 0] / self.resolution).astype(np.int64)
        rows = np.floor(m[..., 1] / self.resolution).astype(np.int64)
        inside = (rows >= 0) & (rows < self.height) & (cols >= 0) & (cols < self.width)
        return rows, cols, inside

    def distance(self, xy: np.ndarray) -> np.ndarray:
        """EDT value (metres) at world points (..., 2); points off the map read 0 (treated as walls)."""
        rows, cols, inside = self.world_to_cell(xy)
        out = np.zeros(rows.shape, dtype=np.float64)
        out[inside] = self.edt[rows[inside], cols[inside]]
        return out

    def is_occupied(self, xy: np.ndarray) -> np.ndarray:
        """Whether world points (..., 2) fall in an occupied cell; points off the map count as occupied."""
        rows, cols, inside = self.world_to_cell(xy)
        out = np.ones(rows.shape, dtype=bool)
        out[inside] = self.occupied[rows[inside], cols[inside]]
        return out

    def occupied_cell_centres(self) -> np.ndarray:
        """(K, 2) world coordinates of the centres of all occupied cells."""
        rows, cols = np.nonzero(self.occupied)
        m = np.stack([(cols + 0.5) * self.resolution, (rows + 0.5) * self.resolution], axis=-1)
        return self.map_to_world(m)

    # ------------------------------------------------------------------ I/O
    @classmethod
    def from_yaml(cls, path: str | Path, *, honour_thresholds: bool = False) -> OccupancyMap:
        """Load a ROS map_server YAML and its image.

        The image is the YAML's ``image:`` key resolved next to the YAML; when that file does not
        exist, ``<yaml stem>.png`` or ``.pgm`` is tried (the paper's maps carry stale ``image:``
        keys). Raises :class:`MapError` naming the file and field on any problem.
        """
        path = Path(path)
        if not path.is_file():
            raise MapError(f"{path}: map YAML not found")
        try:
            meta = yaml.safe_load(path.read_text())
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f"line {mark.line + 1}: " if mark is not None else ""
            raise MapError(f"{path}: does not parse as YAML ({where}"
                           f"{getattr(exc, 'problem', None) or exc}); expected a ROS map_server "
                           "YAML with 'image', 'resolution' and 'origin'") from exc
        except UnicodeDecodeError as exc:
            raise MapError(f"{path}: not a text file ({exc}); expected a ROS map_server YAML") from exc
        if not isinstance(meta, dict):
            raise MapError(f"{path}: expected a mapping with 'image', 'resolution' and 'origin'")
        for key in ("resolution", "origin"):
            if key not in meta:
                raise MapError(f"{path}: missing field '{key}'")
        try:
            resolution = float(meta["resolution"])
        except (TypeError, ValueError) as exc:
            raise MapError(f"{path}: field 'resolution' is not a number: {meta['resolution']!r}") from exc
        origin = meta["origin"]
        if not isinstance(origin, list | tuple) or len(origin) != 3:
            raise MapError(f"{path}: field 'origin' must be a list [x, y, yaw], got {origin!r}")
        try:
            origin_t = tuple(float(v) for v in origin)
        except (TypeError, ValueError) as exc:
            raise MapError(f"{path}: field 'origin' must hold numbers, got {origin!r}") from exc

        image_path = cls._find_image(path, meta.get("image"))
        try:
            with Image.open(image_path) as img:
                grey = np.asarray(img.convert("L"), dtype=np.float64)
        except (UnidentifiedImageError, OSError) as exc:
            raise MapError(f"{image_path}: map image is unreadable ({exc})") from exc
        grey = np.flipud(grey)  # row 0 = bottom of the image = origin side
        if honour_thresholds:
            negate = int(meta.get("negate", 0))
            occ_t = float(meta.get("occupied_thresh", 0.65))
            p = grey / 255.0 if negate else (255.0 - grey) / 255.0
            occupied = p > occ_t
        else:
            occupied = grey <= 128.0
        return cls(occupied=occupied, resolution=resolution, origin=origin_t, source=path)  # type: ignore[arg-type]

    @staticmethod
    def _find_image(yaml_path: Path, image_key: object) -> Path:
        candidates: list[Path] = []
        if isinstance(image_key, str) and image_key:
            p = Path(image_key)
            candidates.append(p if p.is_absolute() else yaml_path.parent / p)
        candidates += [yaml_path.with_suffix(s) for s in _IMAGE_SUFFIXES]
        for c in candidates:
            if c.is_file():
                return c
        tried = ", ".join(str(c) for c in candidates)
        raise MapError(f"{yaml_path}: field 'image': map image not found (tried {tried})")

    def to_yaml(self, path: str | Path) -> Path:
        """Write ``<path>`` (YAML) and ``<stem>.png`` beside it; occupied = black (0), free = white (254)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        image_path = path.with_suffix(".png")
        pixels = np.where(self.occupied, 0, 254).astype(np.uint8)
        Image.fromarray(np.flipud(pixels)).save(image_path, optimize=True)
        meta = {
            "image": image_path.name,
            "resolution": self.resolution,
            "origin": [float(v) for v in self.origin],
            "negate": 0,
            "occupied_thresh": 0.45,
            "free_thresh": 0.196,
        }
        path.write_text(yaml.safe_dump(meta, sort_keys=False))
        return path
