"""Scan-to-command logic of the car node, as plain functions (no ROS, no torch).

The ROS 2 node (:mod:`megadagger.deploy.ros_node`) is a thin shell around these functions, so
everything that decides what the car does is tested without ROS:

* :class:`ObsSpec` (= :class:`megadagger.car.ObservationSpec`): which beams of a LaserScan the
  policy sees (default: the authors' ``ranges[::10]`` of a 1080-beam scan, 108 values, ranges
  clipped to 30 m); training records it in the policy card, :func:`spec_from_policy` reads it;
* :func:`preprocess_ranges`: raw ``ranges`` (1080, or a real Hokuyo's 1081 whose first beam is
  dropped as the authors did) -> observation ``(obs_dim,)`` (``ObsSpec.observe``);
* :func:`check_scan`: the shape and angle checks of an incoming scan (:class:`ScanError`);
* :func:`scan_to_command`: checks, policy, speed scaling ``min(v * speed_scale, max_speed)``
  (the authors: ``min(v/2, 1.5)`` m/s) and steering clip to ±0.4189 rad;
* :class:`Watchdog`: "scans stopped" detection; the node publishes zero speed while it is expired;
* :class:`NativePolicy` / :class:`OnnxPolicy`: ``policy_fn`` callables mapping raw ranges to the
  policy's raw ``[steer, speed]``.

Non-finite ranges follow REP 117: ``NaN`` (invalid) and ``+inf`` (no return) become ``max_range``,
``-inf`` (too close) becomes 0; every range is then clipped to ``[0, max_range]``. The ONNX graph
(:mod:`megadagger.deploy.onnx_export`) implements exactly the same preprocessing.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from megadagger.car import LIDAR_FOV, ObservationSpec, ScanError

ObsSpec = ObservationSpec
"""The observation spec (:class:`megadagger.car.ObservationSpec`), under its earlier name."""
_DEFAULT_SPEC = ObservationSpec()

__all__ = [
    "DriveConfig",
    "NativePolicy",
    "ObsSpec",
    "OnnxPolicy",
    "PolicyFn",
    "ScanError",
    "Watchdog",
    "check_scan",
    "drive_config_for",
    "preprocess_ranges",
    "scan_to_command",
    "shape_command",
    "spec_from_policy",
]

MAX_STEER = 0.4189  # rad, F1TENTH steering limit (simulator's s_max)

PolicyFn = Callable[[np.ndarray], np.ndarray]
"""Raw ranges ``(B,)`` float32 (m) -> the policy's raw action ``(2,)`` = [steer rad, speed m/s]."""


def preprocess_ranges(ranges: np.ndarray, spec: ObsSpec | None = None) -> np.ndarray:
    """Raw ranges -> observation: :meth:`ObservationSpec.observe <megadagger.car.ObservationSpec.observe>`.

    Args:
        ranges: ``(B,)`` or ``(N, B)`` ranges (m), ``B`` in ``spec.input_lengths()``.
        spec: the observation spec (default: the authors' ``[::10]`` of 1080).

    Returns:
        ``(dim,)`` or ``(N, dim)`` float32 observation.
    """
    return (spec or _DEFAULT_SPEC).observe(ranges)


def spec_from_policy(policy: Any, *, where: str | None = None) -> ObsSpec:
    """The observation spec in a policy's card (``policy.card()["observation"]``).

    :meth:`ObservationSpec.for_policy <megadagger.car.ObservationSpec.for_policy>`: a card
    written by training carries the spec; an older one gets the rule for old cards
    (``step = num_beams // obs_dim``) with an :class:`~megadagger.car.ObservationSpecWarning`.

    Raises:
        ObservationSpecError: a malformed spec in the card (the message names the field).
    """
    return ObservationSpec.for_policy(policy, where=where)


@dataclass
class DriveConfig:
    """Node parameters that shape the command (all can be set as ROS parameters).

    Attributes:
        speed_scale: multiplies the policy's speed (0.5: the authors' ``v/2``).
        max_speed: upper speed limit (m/s) after scaling (1.5: the authors).
        min_speed: lower speed limit (m/s); 0 forbids reversing.
        max_steer: steering clip (rad), symmetric.
        expected_angle_min: expected ``angle_min`` of the scan (rad), -2.35 (sim and Hokuyo).
        angle_tol: tolerance on ``angle_min`` and on the scan's angular consistency (rad).
        accepted_beams: accepted ``len(ranges)``; default from the obs spec (1080, 1081).
        watchdog_timeout: seconds without a scan after which zero speed is published.
    """

    speed_scale: float = 0.5
    max_speed: float = 1.5
    min_speed: float = 0.0
    max_steer: float = MAX_STEER
    expected_angle_min: float = -LIDAR_FOV / 2.0  # -2.35 rad
    angle_tol: float = 0.02
    accepted_beams: tuple[int, ...] = field(default=_DEFAULT_SPEC.input_lengths())
    watchdog_timeout: float = 0.5

    def __post_init__(self) -> None:
        if not (self.speed_scale >= 0 and math.isfinite(self.speed_scale)):
            raise ValueError(f"speed_scale must be >= 0, got {self.speed_scale}")
        if not (self.min_speed <= self.max_speed):
            raise ValueError(f"min_speed {self.min_speed} > max_speed {self.max_speed}")
        if not self.max_steer > 0:
            raise ValueError(f"max_steer must be > 0, got {self.max_steer}")
        if not self.watchdog_timeout > 0:
            raise ValueError(f"watchdog_timeout must be > 0, got {self.watchdog_timeout}")
        self.accepted_beams = tuple(int(b) for b in self.accepted_beams)


def drive_config_for(policy_fn: Any, **params: Any) -> DriveConfig:
    """:class:`DriveConfig` for a ``policy_fn``: the scan lengths it takes (``input_lengths``)
    and, when it knows its observation spec (``spec``: :class:`NativePolicy`, an
    :class:`OnnxPolicy` exported with one), ``expected_angle_min = -fov/2``; ``params`` override."""
    kw: dict[str, Any] = {}
    lengths = getattr(policy_fn, "input_lengths", None)
    if lengths is not None:
        kw["accepted_beams"] = tuple(lengths)
    spec = getattr(policy_fn, "spec", None)
    if isinstance(spec, ObservationSpec):
        kw["expected_angle_min"] = spec.angle_min
    return DriveConfig(**(kw | params))


def check_scan(num_ranges: int, angle_min: float, angle_max: float, angle_increment: float,
               config: DriveConfig) -> None:
    """Raise :class:`ScanError` unless the scan has an accepted shape and the expected angles.

    Checks: ``num_ranges`` in ``config.accepted_beams``; ``angle_min`` within ``angle_tol`` of
    ``expected_angle_min``; ``angle_min + (num_ranges - 1) * angle_increment`` within
    ``angle_tol`` of ``angle_max`` (the message is self-consistent).
    """
    if num_ranges not in config.accepted_beams:
        raise ScanError(f"scan has {num_ranges} ranges; this policy accepts "
                        f"{' or '.join(map(str, config.accepted_beams))}")
    vals = (angle_min, angle_max, angle_increment)
    if not all(math.isfinite(v) for v in vals) or angle_increment <= 0:
        raise ScanError(f"scan angles not usable: angle_min={angle_min}, angle_max={angle_max}, "
                        f"angle_increment={angle_increment}")
    if abs(angle_min - config.expected_angle_min) > config.angle_tol:
        raise ScanError(f"scan angle_min {angle_min:.4f} rad, expected "
                        f"{config.expected_angle_min:.4f} ± {config.angle_tol} (is the LiDAR "
                        "mounted/configured as in the simulator?)")
    end = angle_min + (num_ranges - 1) * angle_increment
    if abs(end - angle_max) > config.angle_tol:
        raise ScanError(f"scan inconsistent: angle_min + (n-1)*angle_increment = {end:.4f} rad "
                        f"but angle_max = {angle_max:.4f} rad")


def shape_command(action: np.ndarray, config: DriveConfig) -> tuple[float, float]:
    """The policy's raw ``[steer, speed]`` -> the published ``(steer, speed)``.

    ``speed = clip(v * speed_scale, min_speed, max_speed)``, ``steer = clip(s, ±max_steer)``.
    """
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.size != 2 or not np.isfinite(a).all():
        raise ScanError(f"policy returned {a.tolist()}; expected two finite values [steer, speed]")
    steer = min(max(float(a[0]), -config.max_steer), config.max_steer)
    speed = min(max(float(a[1]) * config.speed_scale, config.min_speed), config.max_speed)
    return steer, speed


def scan_to_command(ranges: Sequence[float] | np.ndarray, angle_min: float, angle_max: float,
                    angle_increment: float, policy_fn: PolicyFn,
                    config: DriveConfig | None = None) -> tuple[float, float]:
    """One LaserScan -> one drive command ``(steering_angle rad, speed m/s)``.

    Args:
        ranges: the scan's ``ranges`` (m), 1080 or 1081 values (see ``config.accepted_beams``).
        angle_min, angle_max, angle_increment: the scan's angles (rad).
        policy_fn: raw ranges ``(B,)`` float32 -> raw action ``(2,)`` (:class:`NativePolicy`,
            :class:`OnnxPolicy`, or any callable).
        config: speed scaling, limits and checks.

    Raises:
        ScanError: bad shape or angles, or a non-finite policy output. The node answers this
            with a zero-speed command.
    """
    cfg = config or DriveConfig()
    r = np.asarray(ranges, dtype=np.float32).reshape(-1)
    check_scan(r.size, angle_min, angle_max, angle_increment, cfg)
    return shape_command(policy_fn(r), cfg)


class Watchdog:
    """Detects that scans stopped: expired until the first :meth:`feed`, and once more than
    ``timeout_s`` seconds passed since the last one. Times are caller-supplied seconds on a
    monotonic clock (the node uses its ROS clock), so the logic is testable.
    """

    def __init__(self, timeout_s: float) -> None:
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        self.timeout_s = float(timeout_s)
        self.last: float | None = None

    def feed(self, now_s: float) -> None:
        """A scan arrived at ``now_s``."""
        self.last = float(now_s)

    def expired(self, now_s: float) -> bool:
        """True when no scan arrived within ``timeout_s`` before ``now_s`` (or never)."""
        return self.last is None or (now_s - self.last) > self.timeout_s


class NativePolicy:
    """``policy_fn`` running a torch :class:`~megadagger.il.policy.MLPPolicy` on CPU.

    Preprocessing is :func:`preprocess_ranges` with the spec from the policy card.
    """

    def __init__(self, policy: Any, spec: ObsSpec | None = None) -> None:
        self.policy = policy.eval()
        self.spec = spec or spec_from_policy(policy)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> NativePolicy:
        """Load a policy directory written by ``MLPPolicy.save``."""
        from megadagger.il.policy import MLPPolicy

        policy = MLPPolicy.load(path)
        return cls(policy, spec_from_policy(policy, where=f"{os.fspath(path)}: observation"))

    @property
    def input_lengths(self) -> tuple[int, ...]:
        return self.spec.input_lengths()

    def __call__(self, ranges: np.ndarray) -> np.ndarray:
        return np.asarray(self.policy.predict(preprocess_ranges(ranges, self.spec)))


class OnnxPolicy:
    """``policy_fn`` running an exported ONNX graph (raw ranges in) with onnxruntime.

    A graph exported for 1080 beams also accepts a 1081-beam scan (its first beam is dropped here,
    as the 1081 graph does internally). ``threads`` sets onnxruntime's intra-op threads.
    """

    def __init__(self, path: str | os.PathLike[str], threads: int = 1) -> None:
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(threads)
        opts.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(os.fspath(path), sess_options=opts,
                                                providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own exception types
            raise ValueError(f"{path}: not a loadable ONNX model ({e})") from e
        inp = self.session.get_inputs()[0]
        self.input_name = inp.name
        length = inp.shape[-1]
        if not isinstance(length, int):
            raise ValueError(f"{path}: ONNX input {inp.name!r} has no fixed length ({inp.shape})")
        self.length = length
        meta = self.session.get_modelmeta().custom_metadata_map
        self.num_beams = int(meta.get("megadagger.num_beams", length))
        self.spec: ObsSpec | None = None  # the layout baked into the graph, if its card says
        try:
            entry = json.loads(meta.get("megadagger.card", "{}")).get("input", {}).get("observation")
        except ValueError:
            entry = None
        if isinstance(entry, dict):
            self.spec = ObsSpec.from_json(entry, where=f"{path}: megadagger.card input.observation")

    @property
    def input_lengths(self) -> tuple[int, ...]:
        """Accepted scan lengths: a 1080-beam graph takes 1080 and 1081, a 1081 graph 1081."""
        if self.length == self.num_beams:
            return (self.length, self.length + 1)
        return (self.length,)

    def __call__(self, ranges: np.ndarray) -> np.ndarray:
        r = np.asarray(ranges, dtype=np.float32).reshape(-1)
        if r.size not in self.input_lengths:
            raise ScanError(f"scan has {r.size} ranges; the ONNX model takes "
                            f"{' or '.join(map(str, self.input_lengths))}")
        r = r[r.size - self.length:]  # a num_beams graph given one range more: the first dropped
        out = self.session.run(None, {self.input_name: r.reshape(1, -1)})[0]
        return np.asarray(out, dtype=np.float32).reshape(-1)
