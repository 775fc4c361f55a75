"""Racing safety and progress scores for the data filter and the conflict resolver.

Control barrier function (the paper's eq. for h, with the sign typo fixed as in the authors'
code): ``h(x) = d(x)² − α²`` where ``d`` is the distance from the ego's centre to an obstacle
point. The discrete-time CBF condition of a transition is

    σ_t = h(x_{t+1}) − (1 − γ)·h(x_t),   0 < γ <= 1,

higher is safer; the data filter treats ``σ_t < threshold`` as unsafe. Two obstacles are scored,
each with its own α: the nearest wall point (centre of the nearest occupied map cell; α = 0.42 m)
and the opponent (centre to centre; α = 0.65 m). The transition's σ is the smaller of the two —
the car must be safe with respect to every obstacle. γ defaults to 0.9, the authors' value (the
paper leaves it open); the constants live in :class:`megadagger.car.CBFParams`. The progress
score is the ego's speed (m/s), as in the paper's ω.
"""

from __future__ import annotations

import numpy as np

from megadagger.car import CBFParams  # the constants, defined once (also used by io.bags)

__all__ = ["CBFParams", "barrier", "cbf_condition", "transition_safety"]


def barrier(distance: np.ndarray, alpha: float) -> np.ndarray:
    """``h = d² − α²`` for distances ``d`` (m)."""
    d = np.asarray(distance, dtype=np.float64)
    return d * d - alpha * alpha


def cbf_condition(h_now: np.ndarray, h_next: np.ndarray, gamma: float) -> np.ndarray:
    """``σ = h(x_{t+1}) − (1 − γ)·h(x_t)``."""
    return np.asarray(h_next) - (1.0 - gamma) * np.asarray(h_now)


def transition_safety(d_wall_now: np.ndarray, d_wall_next: np.ndarray, d_opp_now: np.ndarray,
                      d_opp_next: np.ndarray, params: CBFParams) -> np.ndarray:
    """σ of a transition: the minimum of the wall and opponent conditions."""
    s_wall = cbf_condition(barrier(d_wall_now, params.alpha_wall), barrier(d_wall_next, params.alpha_wall), params.gamma)
    s_opp = cbf_condition(barrier(d_opp_now, params.alpha_opponent), barrier(d_opp_next, params.alpha_opponent), params.gamma)
    return np.minimum(s_wall, s_opp)
