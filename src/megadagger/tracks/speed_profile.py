"""Speed profiles for closed paths: curvature limit + forward (acceleration) and backward (braking) passes.

Model (point-mass, independent longitudinal and lateral limits):

1. curvature limit ``v_lim_i = min(v_max, sqrt(a_lat / |kappa_i|))``, with the curvature first
   smoothed by a centred moving average over ``smoothing_window`` m of arc (sampled paths carry
   point-to-point noise in the discrete curvature);
2. forward pass ``v_{i+1} <= sqrt(v_i^2 + 2 a_accel ds_i)``;
3. backward pass ``v_i <= sqrt(v_{i+1}^2 + 2 a_brake ds_i)``.

On a closed loop both passes start at the point with the lowest curvature limit, which no pass can
lower further, so one lap each is exact. The defaults were chosen so that the paper's General1
lane geometry gives a profile close to the paper's lane files (see docs/tracks.md for the numbers).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SpeedProfileParams", "longitudinal_acceleration", "speed_profile"]


@dataclass(frozen=True)
class SpeedProfileParams:
    """Parameters of :func:`speed_profile`.

    Attributes:
        v_max: speed cap, m/s (the paper's lanes: 8).
        a_lat: lateral acceleration limit, m/s².
        a_accel: longitudinal acceleration limit, m/s².
        a_brake: braking deceleration limit (positive), m/s².
        smoothing_window: arc-length window (m) of the moving average applied to |curvature|.
        v_min: floor, m/s (guards against degenerate curvature spikes).
    """

    v_max: float = 8.0
    a_lat: float = 8.0
    a_accel: float = 3.0
    a_brake: float = 5.0
    smoothing_window: float = 1.0
    v_min: float = 1.0

    def __post_init__(self) -> None:
        for name in ("v_max", "a_lat", "a_accel", "a_brake", "v_min"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SpeedProfileParams.{name} must be positive")
        if self.smoothing_window < 0:
            raise ValueError("SpeedProfileParams.smoothing_window must be >= 0")


def _circular_mean(x: np.ndarray, ds: np.ndarray, window: float) -> np.ndarray:
    n = len(x)
    k = int(round(window / max(float(np.median(ds)), 1e-9) / 2))
    if k <= 0:
        return x
    k = min(k, (n - 1) // 2)
    ext = np.concatenate([x[-k:], x, x[:k]])
    c = np.concatenate([[0.0], np.cumsum(ext)])
    return (c[2 * k + 1:] - c[: -2 * k - 1]) / (2 * k + 1)


def speed_profile(curvature: np.ndarray, seg_len: np.ndarray, params: SpeedProfileParams | None = None) -> np.ndarray:
    """Speed (m/s) at each point of a closed path.

    Args:
        curvature: (N,) curvature at each point, 1/m.
        seg_len: (N,) length of the segment from point i to point i+1 (the last one closes the loop), m.
        params: limits; defaults to ``SpeedProfileParams()``.

    Returns:
        (N,) speeds in [v_min, v_max].
    """
    p = params or SpeedProfileParams()
    kappa = _circular_mean(np.abs(np.asarray(curvature, dtype=np.float64)), seg_len, p.smoothing_window)
    with np.errstate(divide="ignore"):
        v_lim = np.minimum(p.v_max, np.sqrt(p.a_lat / np.maximum(kappa, 1e-12)))
    v_lim = np.maximum(v_lim, p.v_min)
    n = len(v_lim)
    i0 = int(np.argmin(v_lim))
    v = v_lim.copy()
    for k in range(1, n + 1):  # forward: point i0+k-1 -> i0+k
        i, j = (i0 + k - 1) % n, (i0 + k) % n
        v[j] = min(v[j], np.sqrt(v[i] ** 2 + 2.0 * p.a_accel * seg_len[i]))
    for k in range(1, n + 1):  # backward: point i0-k+1 -> i0-k
        j, i = (i0 - k + 1) % n, (i0 - k) % n
        v[i] = min(v[i], np.sqrt(v[j] ** 2 + 2.0 * p.a_brake * seg_len[i]))
    return v


def longitudinal_acceleration(speed: np.ndarray, seg_len: np.ndarray) -> np.ndarray:
    """(N,) acceleration (m/s²) on the segment leaving each point: ``(v_{i+1}^2 - v_i^2) / (2 ds_i)``."""
    v = np.asarray(speed, dtype=np.float64)
    return (np.roll(v, -1) ** 2 - v**2) / (2.0 * seg_len)
