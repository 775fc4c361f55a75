"""Independent, seeded random streams for sensor noise, usable inside numba kernels.

Each stream is one 64-bit SplitMix64 state (Steele, Lea & Flood, 2014): small enough to keep one
per (env, car), fast, and statistically sound for noise. Normals come from the Box–Muller
transform. Streams are seeded from a :class:`numpy.random.SeedSequence`, so a world seed gives
every car in every env its own reproducible stream (upstream f1tenth_gym gives every car the same).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

__all__ = ["fill_normal", "seed_streams"]

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_TWO_M53 = 1.0 / 9007199254740992.0  # 2**-53


def seed_streams(seed: int | np.random.SeedSequence | None, n: int) -> np.ndarray:
    """(n,) uint64 initial states of n independent streams derived from ``seed``."""
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    return ss.generate_state(max(n, 1), dtype=np.uint64)[:n].copy() if n > 0 else np.zeros(0, np.uint64)


@nb.njit(cache=True, inline="always")
def next_uniform(state: np.ndarray, k: int) -> float:
    """Advance stream ``k`` of ``state`` and return a uniform double in (0, 1)."""
    s = state[k] + _GOLDEN
    state[k] = s
    z = s
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    z = z ^ (z >> _S31)
    return (float(z >> _S11) + 0.5) * _TWO_M53


@nb.njit(cache=True)
def fill_normal(state: np.ndarray, k: int, out: np.ndarray) -> None:
    """Fill ``out`` with standard normal draws from stream ``k`` (Marsaglia's polar method)."""
    n = out.shape[0]
    i = 0
    while i < n:
        u = 2.0 * next_uniform(state, k) - 1.0
        v = 2.0 * next_uniform(state, k) - 1.0
        q = u * u + v * v
        if q >= 1.0 or q == 0.0:
            continue
        f = math.sqrt(-2.0 * math.log(q) / q)
        out[i] = u * f
        if i + 1 < n:
            out[i + 1] = v * f
        i += 2
