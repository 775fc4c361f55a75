"""The F1TENTH car as every racing layer sees it, defined once (numpy only).

* the car's footprint: :data:`CAR_LENGTH` × :data:`CAR_WIDTH` (m), used by the simulator's
  collision and ray-casting, the experts' gap checks, rendering and the drive window;
* its LiDAR: :data:`LIDAR_NUM_BEAMS` beams over :data:`LIDAR_FOV` rad, ranges up to
  :data:`LIDAR_MAX_RANGE` m (:func:`beam_angles`);
* :class:`ObservationSpec`: which beams of a scan form the policy's observation (the authors'
  ``ranges[::10]`` of 1080 beams, 108 values, 30 m by default) and the scan -> observation
  function. The simulator traces only the selected beams (:meth:`ObservationSpec.angles`); a
  real or recorded scan goes through :meth:`ObservationSpec.observe`. Training writes the spec
  into the policy card (``policy.json`` -> ``"observation"``, :meth:`ObservationSpec.to_json`)
  and drive sessions and bag imports into each rollout record; evaluation, ``drive --policy``,
  ONNX export, the ROS node and bag import read a card with :meth:`ObservationSpec.for_policy`,
  ``train --dataset`` a recording with :meth:`ObservationSpec.for_dataset` (one rule for a card
  or recording without a layout: ``step = num_beams // dim``, with a warning). This module is
  the only place in ``src/`` where the scan's beam count and the stride of 10 are written as
  numbers (tests/test_observation_spec.py checks it);
* :class:`CBFParams`: the constants of the control-barrier safety score (α of the walls and of
  the opponent, γ), shared by the scenario's σ (:mod:`megadagger.scenarios.safety`) and the
  scan-based σ of imported bags (:func:`megadagger.io.bags.scan_safety`).

This module imports nothing from megadagger, so the simulator, the scenarios, deployment, bag I/O
and the CLI all import it; the learning core (:mod:`megadagger.il`) does not (it knows no racing).
"""

from __future__ import annotations

import math
import numbers
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "CAR_LENGTH",
    "CAR_WIDTH",
    "CBF_ALPHA_OPPONENT",
    "CBF_ALPHA_WALL",
    "CBF_GAMMA",
    "CBFParams",
    "LIDAR_FOV",
    "LIDAR_MAX_RANGE",
    "LIDAR_NUM_BEAMS",
    "OBS_KIND",
    "ObservationSpec",
    "ObservationSpecError",
    "ObservationSpecWarning",
    "ScanError",
    "beam_angles",
]

# ---------------------------------------------------------------------------------- the car
CAR_LENGTH = 0.58  # m, bumper to bumper (F1TENTH)
CAR_WIDTH = 0.31  # m

# ---------------------------------------------------------------------------------- its LiDAR
LIDAR_NUM_BEAMS = 1080  # beams of the simulated scan (a real Hokuyo UST-10LX gives 1081)
LIDAR_FOV = 4.7  # rad, first to last beam
LIDAR_MAX_RANGE = 30.0  # m

# ---------------------------------------------------------------------------------- CBF score
CBF_ALPHA_WALL = 0.42  # m, safety radius against the nearest wall point
CBF_ALPHA_OPPONENT = 0.65  # m, safety radius against the opponent (centre to centre)
CBF_GAMMA = 0.9  # the authors' decay rate (the paper leaves it open)

OBS_KIND = "laserscan_beams"
"""``"kind"`` of a LiDAR observation spec in a policy card."""


def beam_angles(num_beams: int = LIDAR_NUM_BEAMS, fov: float = LIDAR_FOV) -> np.ndarray:
    """Relative beam angles (B,) in radians: ``-fov/2 + i·fov/(B−1)``, right to left."""
    if num_beams < 1:
        raise ValueError(f"num_beams must be >= 1, got {num_beams}")
    if num_beams == 1:
        return np.zeros(1)
    return -fov / 2.0 + np.arange(num_beams) * (fov / (num_beams - 1))


@dataclass(frozen=True)
class CBFParams:
    """CBF parameters: ``alpha_wall``/``alpha_opponent`` (m), ``gamma`` in (0, 1]."""

    alpha_wall: float = CBF_ALPHA_WALL
    alpha_opponent: float = CBF_ALPHA_OPPONENT
    gamma: float = CBF_GAMMA

    def __post_init__(self) -> None:
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"CBFParams.gamma must be in (0, 1], got {self.gamma!r}")
        if self.alpha_wall < 0 or self.alpha_opponent < 0:
            raise ValueError("CBFParams alphas must be >= 0")


class ScanError(ValueError):
    """A scan (or the policy's answer to it) cannot be turned into an observation / command."""


class ObservationSpecError(ValueError):
    """A malformed observation spec; the message names the field (and the file, if known)."""


class ObservationSpecWarning(UserWarning):
    """A policy card without an observation layout: the layout was guessed from its size."""


_INT_FIELDS = ("num_beams", "step", "offset", "dim")
_FLOAT_FIELDS = ("max_range", "fov")
_REQUIRED = ("kind", "num_beams", "step", "offset", "dim", "max_range")
_OPTIONAL = ("fov",)  # absent from cards written before it was recorded: LIDAR_FOV


def _is_int(v: Any) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _is_real(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


@dataclass(frozen=True)
class ObservationSpec:
    """Which beams of a LiDAR scan form the policy's observation.

    The observation is ``dim`` beams of a ``num_beams`` scan, ``offset, offset + step, …``,
    each range clipped to ``[0, max_range]`` m (non-finite ranges per REP 117: ``NaN`` and
    ``+inf`` -> ``max_range``, ``-inf`` -> 0). A scan of ``num_beams + 1`` ranges (a real Hokuyo's
    1081) has its first beam dropped, as the authors did.

    Attributes:
        num_beams: beams of the full scan (1080).
        step: beam stride (10: the authors' ``ranges[::10]``).
        offset: first beam taken (0).
        dim: number of observation values; default (``None``) as many as fit:
            ``len(range(offset, num_beams, step))`` (108 for the defaults).
        max_range: clip range (m), 30.
        fov: angle from the first to the last beam of the full scan (rad), 4.7.

    Raises:
        ObservationSpecError: a field is out of range (the message names it).
    """

    num_beams: int = LIDAR_NUM_BEAMS
    step: int = 10
    offset: int = 0
    dim: int = None  # type: ignore[assignment]  # None -> as many beams as fit (set in __post_init__)
    max_range: float = LIDAR_MAX_RANGE
    fov: float = LIDAR_FOV

    def __post_init__(self) -> None:
        where = "observation spec"
        for name in _INT_FIELDS:
            v = getattr(self, name)
            if name == "dim" and v is None:
                continue
            if not _is_int(v):
                raise ObservationSpecError(f"{where}: {name} must be an integer, got {v!r}")
            object.__setattr__(self, name, int(v))
        for name in _FLOAT_FIELDS:
            v = getattr(self, name)
            if not _is_real(v):
                raise ObservationSpecError(f"{where}: {name} must be a number, got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.num_beams < 1:
            raise ObservationSpecError(f"{where}: num_beams must be >= 1, got {self.num_beams}")
        if self.step < 1:
            raise ObservationSpecError(f"{where}: step must be >= 1, got {self.step}")
        if not 0 <= self.offset < self.num_beams:
            raise ObservationSpecError(f"{where}: offset must be in [0, num_beams = "
                                       f"{self.num_beams}), got {self.offset}")
        if self.dim is None:
            object.__setattr__(self, "dim", len(range(self.offset, self.num_beams, self.step)))
        if self.dim < 1:
            raise ObservationSpecError(f"{where}: dim must be >= 1, got {self.dim}")
        last = self.offset + self.step * (self.dim - 1)
        if last >= self.num_beams:
            raise ObservationSpecError(
                f"{where}: dim {self.dim} with offset {self.offset} and step {self.step} selects "
                f"beam {last}, beyond num_beams {self.num_beams} (at most "
                f"{len(range(self.offset, self.num_beams, self.step))} values fit)")
        if not (math.isfinite(self.max_range) and self.max_range > 0):
            raise ObservationSpecError(f"{where}: max_range must be a positive number of "
                                       f"metres, got {self.max_range}")
        if not (math.isfinite(self.fov) and 0 < self.fov <= 2 * math.pi):
            raise ObservationSpecError(f"{where}: fov must be in (0, 2π] rad, got {self.fov}")

    # ------------------------------------------------------------------ layout
    def indices(self) -> np.ndarray:
        """Selected beam indices ``(dim,)`` (int64) into a ``num_beams`` scan."""
        return self.offset + self.step * np.arange(self.dim, dtype=np.int64)

    def angles(self) -> np.ndarray:
        """Relative angles ``(dim,)`` (rad) of the selected beams: what the simulator traces."""
        return beam_angles(self.num_beams, self.fov)[self.offset::self.step][: self.dim]

    def input_lengths(self) -> tuple[int, int]:
        """Accepted raw scan lengths: ``num_beams`` and ``num_beams + 1`` (first beam dropped)."""
        return (self.num_beams, self.num_beams + 1)

    def dropped_beams(self, num_ranges: int) -> int:
        """Leading ranges of a ``num_ranges``-range scan that are not beams of the layout: 0 for
        ``num_beams``, 1 for ``num_beams + 1`` (a real Hokuyo's 1081: the first is dropped, as
        the authors did).

        Raises:
            ScanError: ``num_ranges`` is not in :meth:`input_lengths`.
        """
        if num_ranges not in self.input_lengths():
            raise ScanError(f"scan has {num_ranges} ranges; expected {self.num_beams} or "
                            f"{self.num_beams + 1}")
        return int(num_ranges) - self.num_beams

    def raw_slice(self, num_ranges: int) -> slice:
        """The slice of a raw ``num_ranges``-range scan that gives the observation's beams
        (``dropped_beams + offset``, stride ``step``, ``dim`` of them): what the ONNX graph cuts."""
        start = self.dropped_beams(num_ranges) + self.offset
        return slice(start, start + self.step * (self.dim - 1) + 1, self.step)

    def describe(self) -> str:
        """The layout in words, for messages: e.g. ``"108 values: every 10th beam of 1080 from
        beam 0, clipped to 30 m"``."""
        return (f"{self.dim} values: every {self.step}th beam of {self.num_beams} from beam "
                f"{self.offset}, clipped to {self.max_range:g} m")

    @property
    def angle_min(self) -> float:
        """Angle of the full scan's first beam (rad), ``-fov/2``."""
        return -self.fov / 2.0

    # ------------------------------------------------------------------ scan -> observation
    def observe(self, ranges: np.ndarray) -> np.ndarray:
        """Raw scans -> observations (vectorised).

        Args:
            ranges: ``(B,)`` or ``(..., B)`` ranges (m), ``B`` in :meth:`input_lengths`.

        Returns:
            ``(dim,)`` or ``(..., dim)`` float32.

        Raises:
            ScanError: ``B`` is neither ``num_beams`` nor ``num_beams + 1``.
        """
        r = np.asarray(ranges, dtype=np.float32)
        drop = self.dropped_beams(r.shape[-1] if r.ndim else 0)
        x = r[..., drop + self.indices()]
        m = np.float32(self.max_range)
        x = np.nan_to_num(x, nan=m, posinf=m, neginf=np.float32(0.0))
        return np.clip(x, np.float32(0.0), m).astype(np.float32, copy=False)

    # ------------------------------------------------------------------ JSON
    def to_json(self) -> dict[str, Any]:
        """JSON-able form, as stored in a policy card's ``"observation"`` entry."""
        return {"kind": OBS_KIND, "num_beams": self.num_beams, "step": self.step,
                "offset": self.offset, "dim": self.dim, "max_range": self.max_range,
                "fov": self.fov}

    to_card = to_json  # the name of earlier releases

    @classmethod
    def from_json(cls, data: Any, *, where: str = "observation spec") -> ObservationSpec:
        """The spec written by :meth:`to_json`, validated.

        Args:
            data: the mapping (``kind``, ``num_beams``, ``step``, ``offset``, ``dim``,
                ``max_range``, optional ``fov``).
            where: names the source in error messages, e.g. ``"policy/policy.json: observation"``.

        Raises:
            ObservationSpecError: not a mapping, wrong ``kind``, a missing, unknown or
                ill-typed field, or values out of range; the message names the field.
        """
        if not isinstance(data, Mapping):
            raise ObservationSpecError(f"{where}: expected an object with fields "
                                       f"{', '.join(_REQUIRED)}, got {type(data).__name__}")
        unknown = sorted(set(data) - set(_REQUIRED) - set(_OPTIONAL))
        if unknown:
            raise ObservationSpecError(f"{where}: unknown field {unknown[0]!r} (fields: "
                                       f"{', '.join(_REQUIRED + _OPTIONAL)})")
        for name in _REQUIRED:
            if name not in data:
                raise ObservationSpecError(f"{where}: missing field {name!r}")
        if data["kind"] != OBS_KIND:
            raise ObservationSpecError(f"{where}: kind must be {OBS_KIND!r}, got "
                                       f"{data['kind']!r}")
        for name in _INT_FIELDS:
            if not _is_int(data[name]):
                raise ObservationSpecError(f"{where}: {name} must be an integer, got "
                                           f"{data[name]!r}")
        for name in _FLOAT_FIELDS:
            if name in data and not (_is_real(data[name]) and math.isfinite(data[name])):
                raise ObservationSpecError(f"{where}: {name} must be a finite number, got "
                                           f"{data[name]!r}")
        kw = {k: data[k] for k in (*_INT_FIELDS, *_FLOAT_FIELDS) if k in data}
        try:
            return cls(**kw)
        except ObservationSpecError as e:
            raise ObservationSpecError(str(e).replace("observation spec", where, 1)) from None

    @classmethod
    def from_card(cls, obs: Any, obs_dim: int | None = None, *,
                  where: str = "policy card: observation") -> ObservationSpec:
        """The spec of a policy card's ``"observation"`` entry.

        A card written by training holds the full spec (``"kind"`` present): it is read with
        :meth:`from_json` and must agree with ``obs_dim``. A card without it (a policy saved
        before training recorded the layout: ``None`` or ``{"dim": d}``, possibly with some of
        ``num_beams``, ``step``, ``offset``, ``max_range``) gets the rule of those releases —
        missing keys take the defaults and ``step = num_beams // dim`` — with an
        :class:`ObservationSpecWarning` that says so.

        Raises:
            ObservationSpecError: a malformed spec, or ``dim`` != ``obs_dim``.
        """
        if isinstance(obs, Mapping) and "kind" in obs:
            spec = cls.from_json(obs, where=where)
        elif obs is None or isinstance(obs, Mapping):
            spec = cls._legacy(dict(obs or {}), obs_dim, where)
        else:
            raise ObservationSpecError(f"{where}: expected an object, got {type(obs).__name__}")
        if obs_dim is not None and spec.dim != int(obs_dim):
            raise ObservationSpecError(f"{where}: dim {spec.dim} != the policy's obs_dim "
                                       f"{int(obs_dim)}")
        return spec

    @classmethod
    def for_policy(cls, policy: Any, *, where: str | None = None) -> ObservationSpec:
        """The observation layout a policy was trained on: the one reader of a policy card.

        Evaluation, ``drive --policy``, ONNX export, the ROS node and bag import all call this.
        A card written by training records the layout and gives it. **The rule for an old card**
        (no ``"observation"`` layout: ``None`` or ``{"dim": d}``, saved before training wrote it)
        is that of :meth:`from_card`: the missing fields take the defaults and
        ``step = num_beams // dim`` (108 values -> every 10th beam, the simulator's layout; 54
        -> every 20th), with an :class:`ObservationSpecWarning` that says so.

        Args:
            policy: an object with ``card()`` (and ``obs_dim``), such as ``MLPPolicy``, or the
                card itself (the content of ``policy.json``: ``"observation"``, ``"obs_dim"``).
            where: names the source in messages (default ``"policy card: observation"``).

        Raises:
            ObservationSpecError: the policy has no card, the card's layout is malformed, or its
                ``dim`` differs from the policy's ``obs_dim`` (the message names the field).
        """
        where = where or "policy card: observation"
        if isinstance(policy, Mapping):
            card: Any = policy
        else:
            get = getattr(policy, "card", None)
            if not callable(get):
                raise ObservationSpecError(f"{where}: {type(policy).__name__} has no policy card "
                                           "(card()) to read the observation layout from")
            card = get()
        if not isinstance(card, Mapping):
            raise ObservationSpecError(f"{where}: the policy card is not an object")
        obs_dim = getattr(policy, "obs_dim", None) if not isinstance(policy, Mapping) else None
        if obs_dim is None:
            obs_dim = card.get("obs_dim")
        return cls.from_card(card.get("observation"), obs_dim, where=where)

    @classmethod
    def for_dataset(cls, dataset: Any, *, where: str = "dataset") -> ObservationSpec:
        """The observation layout of a recording (``drive`` sessions and bag imports record it
        in every rollout record, ``"observation"``): the one reader of a dataset's layout.

        The rollouts that record a layout must agree, and it must give the samples' ``obs_dim``
        values. A recording in which no rollout records one (made before they did) gets the
        rule for an old policy card (:meth:`for_policy`), with its warning.

        Args:
            dataset: anything with ``rollouts`` (a list of rollout records) and ``obs_dim``, such
                as :class:`megadagger.il.Dataset`.
            where: names the source in messages (the file).

        Raises:
            ObservationSpecError: a malformed layout, rollouts that disagree, or a layout whose
                ``dim`` is not ``obs_dim``.
        """
        obs_dim = int(dataset.obs_dim)
        entries = [(r.get("rollout_id"), r["observation"]) for r in dataset.rollouts
                   if isinstance(r, Mapping) and "observation" in r]
        if not entries:
            return cls.from_card(None, obs_dim, where=f"{where}: observation")
        specs = {cls.from_json(e, where=f"{where}: rollout {rid} observation") for rid, e in entries}
        if len(specs) > 1:
            raise ObservationSpecError(f"{where}: the rollouts were recorded with different "
                                       "observation layouts: "
                                       + "; ".join(str(s.to_json()) for s in specs))
        spec = specs.pop()
        if spec.dim != obs_dim:
            raise ObservationSpecError(f"{where}: the rollouts record observation "
                                       f"{spec.to_json()} but the samples have {obs_dim} values")
        return spec

    @classmethod
    def _legacy(cls, obs: dict[str, Any], obs_dim: int | None, where: str) -> ObservationSpec:
        for name in ("dim", *_INT_FIELDS):
            if name in obs and not _is_int(obs[name]):
                raise ObservationSpecError(f"{where}: {name} must be an integer, got "
                                           f"{obs[name]!r}")
        dim = int(obs.get("dim", obs_dim if obs_dim is not None else cls().dim))
        if dim < 1:
            raise ObservationSpecError(f"{where}: dim must be >= 1, got {dim}")
        num_beams = int(obs.get("num_beams", LIDAR_NUM_BEAMS))
        step = int(obs.get("step", max(1, num_beams // dim)))
        kw = {"num_beams": num_beams, "step": step, "offset": obs.get("offset", 0), "dim": dim,
              "max_range": obs.get("max_range", LIDAR_MAX_RANGE)}
        try:
            spec = cls(**kw)
        except ObservationSpecError as e:
            raise ObservationSpecError(str(e).replace("observation spec", where, 1)) from None
        if obs_dim is not None and spec.dim != int(obs_dim):
            raise ObservationSpecError(f"{where}: dim {spec.dim} != the policy's obs_dim "
                                       f"{int(obs_dim)}")
        guess = "" if "step" in obs else f" (step = {num_beams} // {dim} = {step})"
        warnings.warn(ObservationSpecWarning(
            f"{where}: no observation layout recorded (a policy saved before training wrote "
            f"it); assuming {spec.dim} beams {spec.offset}, {spec.offset + spec.step}, ... of a "
            f"{spec.num_beams}-beam scan{guess}, clipped to {spec.max_range:g} m"), stacklevel=3)
        return spec
